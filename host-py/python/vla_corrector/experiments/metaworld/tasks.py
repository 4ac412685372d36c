"""MetaWorld v3 task lists: difficulty splits, task texts, and the default task set.

The splits and the task texts are copied as data from LeRobot 0.6.1,
``lerobot/envs/metaworld_config.json`` (keys ``DIFFICULTY_TO_TASKS`` and
``TASK_DESCRIPTIONS``; sha256 ``29a6eb98...1c9b94``).  They are copied rather than
imported because importing ``lerobot.envs.metaworld`` pulls in LeRobot's vector-env
machinery, and because a copy keeps our experiments stable if LeRobot edits its lists.
The splits are the ones the paper and LeRobot use (easy 28, medium 11, hard 6,
very hard 5 = the 50 MT50 tasks).

``DEFAULT_TASKS`` holds two tasks per split whose scripted experts succeed reliably
under our environment settings (see ``EXPERT_SUCCESS`` for the measurement that chose
them and ``python -m vla_corrector.experiments.metaworld expert-check`` to redo it).
"""

from __future__ import annotations

from typing import Final

__all__ = [
    "DIFFICULTY_TO_TASKS",
    "TASK_DESCRIPTIONS",
    "SPLITS",
    "ALL_TASKS",
    "DEFAULT_TASKS",
    "EXPERT_SUCCESS",
    "split_of",
    "task_text",
    "resolve_tasks",
]

#: Difficulty split -> task names (LeRobot 0.6.1 ``DIFFICULTY_TO_TASKS``, order kept).
DIFFICULTY_TO_TASKS: Final[dict[str, tuple[str, ...]]] = {
    'easy': (
        'button-press-v3',
        'button-press-topdown-v3',
        'button-press-topdown-wall-v3',
        'button-press-wall-v3',
        'coffee-button-v3',
        'dial-turn-v3',
        'door-close-v3',
        'door-lock-v3',
        'door-open-v3',
        'door-unlock-v3',
        'drawer-close-v3',
        'drawer-open-v3',
        'faucet-close-v3',
        'faucet-open-v3',
        'handle-press-v3',
        'handle-press-side-v3',
        'handle-pull-v3',
        'handle-pull-side-v3',
        'lever-pull-v3',
        'plate-slide-v3',
        'plate-slide-back-v3',
        'plate-slide-back-side-v3',
        'plate-slide-side-v3',
        'reach-v3',
        'reach-wall-v3',
        'window-close-v3',
        'window-open-v3',
        'peg-unplug-side-v3',
    ),
    'medium': (
        'basketball-v3',
        'bin-picking-v3',
        'box-close-v3',
        'coffee-pull-v3',
        'coffee-push-v3',
        'hammer-v3',
        'peg-insert-side-v3',
        'push-wall-v3',
        'soccer-v3',
        'sweep-v3',
        'sweep-into-v3',
    ),
    'hard': (
        'assembly-v3',
        'hand-insert-v3',
        'pick-out-of-hole-v3',
        'pick-place-v3',
        'push-v3',
        'push-back-v3',
    ),
    'very_hard': (
        'shelf-place-v3',
        'disassemble-v3',
        'stick-pull-v3',
        'stick-push-v3',
        'pick-place-wall-v3',
    ),
}

#: Task name -> the task text LeRobot uses as the language instruction.
TASK_DESCRIPTIONS: Final[dict[str, str]] = {
    'assembly-v3': 'Pick up a nut and place it onto a peg',
    'basketball-v3': 'Dunk the basketball into the basket',
    'bin-picking-v3': 'Grasp the puck from one bin and place it into another bin',
    'box-close-v3': 'Grasp the cover and close the box with it',
    'button-press-topdown-v3': 'Press a button from the top',
    'button-press-topdown-wall-v3': 'Bypass a wall and press a button from the top',
    'button-press-v3': 'Press a button',
    'button-press-wall-v3': 'Bypass a wall and press a button',
    'coffee-button-v3': 'Push a button on the coffee machine',
    'coffee-pull-v3': 'Pull a mug from a coffee machine',
    'coffee-push-v3': 'Push a mug under a coffee machine',
    'dial-turn-v3': 'Rotate a dial 180 degrees',
    'disassemble-v3': 'Pick a nut out of a peg',
    'door-close-v3': 'Close a door with a revolving joint',
    'door-lock-v3': 'Lock the door by rotating the lock clockwise',
    'door-open-v3': 'Open a door with a revolving joint',
    'door-unlock-v3': 'Unlock the door by rotating the lock counter-clockwise',
    'drawer-close-v3': 'Push and close a drawer',
    'drawer-open-v3': 'Open a drawer',
    'faucet-close-v3': 'Rotate the faucet clockwise',
    'faucet-open-v3': 'Rotate the faucet counter-clockwise',
    'hammer-v3': 'Hammer a screw on the wall',
    'hand-insert-v3': 'Insert the gripper into a hole',
    'handle-press-side-v3': 'Press a handle down sideways',
    'handle-press-v3': 'Press a handle down',
    'handle-pull-side-v3': 'Pull a handle up sideways',
    'handle-pull-v3': 'Pull a handle up',
    'lever-pull-v3': 'Pull a lever down 90 degrees',
    'peg-insert-side-v3': 'Insert a peg sideways',
    'peg-unplug-side-v3': 'Unplug a peg sideways',
    'pick-out-of-hole-v3': 'Pick up a puck from a hole',
    'pick-place-v3': 'Pick and place a puck to a goal',
    'pick-place-wall-v3': 'Pick a puck, bypass a wall and place the puck',
    'plate-slide-back-side-v3': 'Get a plate from the cabinet sideways',
    'plate-slide-back-v3': 'Get a plate from the cabinet',
    'plate-slide-side-v3': 'Slide a plate into a cabinet sideways',
    'plate-slide-v3': 'Slide a plate into a cabinet',
    'push-back-v3': 'Push the puck to a goal',
    'push-v3': 'Push the puck to a goal',
    'push-wall-v3': 'Bypass a wall and push a puck to a goal',
    'reach-v3': 'Reach a goal position',
    'reach-wall-v3': 'Bypass a wall and reach a goal',
    'shelf-place-v3': 'Pick and place a puck onto a shelf',
    'soccer-v3': 'Kick a soccer into the goal',
    'stick-pull-v3': 'Grasp a stick and pull a box with the stick',
    'stick-push-v3': 'Grasp a stick and push a box using the stick',
    'sweep-into-v3': 'Sweep a puck into a hole',
    'sweep-v3': 'Sweep a puck off the table',
    'window-close-v3': 'Push and close a window',
    'window-open-v3': 'Push and open a window',
}

#: The split names in order of difficulty.
SPLITS: Final[tuple[str, ...]] = tuple(DIFFICULTY_TO_TASKS)

#: Every task in split order.
ALL_TASKS: Final[tuple[str, ...]] = tuple(t for ts in DIFFICULTY_TO_TASKS.values() for t in ts)

#: Scripted-expert success per task: ``(successes, episodes, median first-success step)`` over the
#: collection seeds 0..9, 300-step episodes, no early stop, MetaWorld 3.0.0 / MuJoCo 3.3.0
#: (``python -m vla_corrector.experiments.metaworld expert-check --tasks all --workdir W``).
EXPERT_SUCCESS: Final[dict[str, tuple[int, int, int | None]]] = {
    'button-press-v3': (10, 10, 60),
    'button-press-topdown-v3': (10, 10, 67),
    'button-press-topdown-wall-v3': (10, 10, 58),
    'button-press-wall-v3': (10, 10, 66),
    'coffee-button-v3': (10, 10, 38),
    'dial-turn-v3': (10, 10, 73),
    'door-close-v3': (10, 10, 66),
    'door-lock-v3': (10, 10, 64),
    'door-open-v3': (10, 10, 84),
    'door-unlock-v3': (10, 10, 44),
    'drawer-close-v3': (10, 10, 78),
    'drawer-open-v3': (10, 10, 89),
    'faucet-close-v3': (10, 10, 66),
    'faucet-open-v3': (10, 10, 60),
    'handle-press-v3': (10, 10, 36),
    'handle-press-side-v3': (10, 10, 45),
    'handle-pull-v3': (10, 10, 105),
    'handle-pull-side-v3': (10, 10, 85),
    'lever-pull-v3': (10, 10, 80),
    'plate-slide-v3': (10, 10, 51),
    'plate-slide-back-v3': (10, 10, 57),
    'plate-slide-back-side-v3': (10, 10, 45),
    'plate-slide-side-v3': (10, 10, 48),
    'reach-v3': (10, 10, 45),
    'reach-wall-v3': (10, 10, 46),
    'window-close-v3': (10, 10, 81),
    'window-open-v3': (10, 10, 89),
    'peg-unplug-side-v3': (10, 10, 124),
    'basketball-v3': (10, 10, 95),
    'bin-picking-v3': (10, 10, 111),
    'box-close-v3': (9, 10, 103),
    'coffee-pull-v3': (10, 10, 79),
    'coffee-push-v3': (10, 10, 56),
    'hammer-v3': (10, 10, 71),
    'peg-insert-side-v3': (10, 10, 94),
    'push-wall-v3': (10, 10, 80),
    'soccer-v3': (9, 10, 84),
    'sweep-v3': (10, 10, 88),
    'sweep-into-v3': (9, 10, 52),
    'assembly-v3': (10, 10, 90),
    'hand-insert-v3': (10, 10, 61),
    'pick-out-of-hole-v3': (10, 10, 114),
    'pick-place-v3': (10, 10, 53),
    'push-v3': (10, 10, 61),
    'push-back-v3': (7, 10, 123),
    'shelf-place-v3': (10, 10, 96),
    'disassemble-v3': (10, 10, 116),
    'stick-pull-v3': (8, 10, 120),
    'stick-push-v3': (10, 10, 74),
    'pick-place-wall-v3': (10, 10, 96),
}

#: The default task set, two per split.  Chosen from ``EXPERT_SUCCESS`` by: (1) the expert solved
#: 10/10 seeds; (2) the task has a free object and a goal, so the disturbance suite's phase-triggered
#: "move the object before the grasp" / "move the goal after the grasp" applies (grasp-and-place
#: preferred, one push task where a split offers it); (3) a short median success step (cheap demos,
#: room to recover within 300 steps).
DEFAULT_TASKS: Final[tuple[str, ...]] = (
    # easy: slide a plate to a goal; grasp a peg and pull it out sideways
    "plate-slide-v3",
    "peg-unplug-side-v3",
    # medium: grasp a ball and dunk it; push a puck around a wall
    "basketball-v3",
    "push-wall-v3",
    # hard: pick and place a puck; push a puck
    "pick-place-v3",
    "push-v3",
    # very hard: pick and place onto a shelf; pick and place over a wall
    "shelf-place-v3",
    "pick-place-wall-v3",
)


def split_of(task: str) -> str:
    """The difficulty split of ``task``; ``ValueError`` for an unknown task."""
    for split, tasks in DIFFICULTY_TO_TASKS.items():
        if task in tasks:
            return split
    raise ValueError(f"unknown MetaWorld v3 task {task!r}")


def task_text(task: str) -> str:
    """The language instruction of ``task`` (LeRobot's text); ``ValueError`` for an unknown task."""
    try:
        return TASK_DESCRIPTIONS[task]
    except KeyError:
        raise ValueError(f"unknown MetaWorld v3 task {task!r}") from None


def resolve_tasks(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Expand a task spec: names, split names (``easy`` ...), ``default`` or ``all``; comma separated.

    Order is kept and duplicates are dropped.  ``ValueError`` names an unknown entry.
    """
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for raw in items:
        item = raw.strip()
        if not item:
            continue
        if item == "default":
            names: tuple[str, ...] = DEFAULT_TASKS
        elif item == "all":
            names = ALL_TASKS
        elif item in DIFFICULTY_TO_TASKS:
            names = DIFFICULTY_TO_TASKS[item]
        else:
            name = item if item.endswith("-v3") else f"{item}-v3"
            if name not in TASK_DESCRIPTIONS:
                raise ValueError(f"tasks: unknown task or split {item!r}")
            names = (name,)
        out.extend(n for n in names if n not in out)
    if not out:
        raise ValueError("tasks: empty task list")
    return tuple(out)
