"""``vlac``, the command line of vla_corrector: ``vlac SUBCOMMAND [options]`` (``vlac --help`` lists them).

Subcommands live in a registry: a :class:`Command` is ``(name, help, add_arguments, run)``, where
``add_arguments(parser)`` declares its options on its own ``argparse`` sub-parser and ``run(args) -> int``
does the work and returns the exit status. Add one with :func:`register` at import time of this module
(or of a module this one imports). A user error (missing file, bad data, bad option combination) is a
:class:`CliError`: ``main`` prints it as one line ``vlac NAME: error: MESSAGE`` on stderr and returns 2,
no traceback (``vlac --debug ...`` re-raises it instead). Heavy imports (torch, lerobot) happen inside
``run``, so ``vlac --help`` stays fast.

Subcommands here:

- ``metaworld``: the MetaWorld reproduction's cached stages (:mod:`vla_corrector.experiments.metaworld`).
- ``convert``: the authors' ``best_*.pt`` corrector checkpoints into ``model.safetensors`` + ``config.json``
  (:mod:`vla_corrector.convert`).
- ``train-corrector``: train the corrector MLP ``M(Z_t, a_t) -> Z_{t+k} - Z_t`` on latent episodes
  (:mod:`vla_corrector.train`) and write ``model.safetensors``, ``config.json`` (loadable with
  ``vla_corrector.Corrector.load``), ``history.json`` and ``loss.png``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["COMMANDS", "CliError", "Command", "build_parser", "main", "register"]


class CliError(Exception):
    """A user error: ``main`` prints ``vlac NAME: error: MESSAGE`` on stderr and returns 2."""


@dataclass(frozen=True)
class Command:
    """One subcommand: ``vlac NAME``. ``add_arguments(parser)`` declares its options; ``run(args)``
    returns the exit status (0 success) or raises :class:`CliError` for user errors."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str | None = None


COMMANDS: dict[str, Command] = {}
"""The registry, by name, in registration order (the order of ``vlac --help``)."""


def register(command: Command) -> Command:
    """Adds ``command`` to :data:`COMMANDS` (ValueError if the name is taken); returns it."""
    if command.name in COMMANDS:
        raise ValueError(f"vlac: subcommand {command.name!r} registered twice")
    COMMANDS[command.name] = command
    return command


def build_parser() -> argparse.ArgumentParser:
    """The ``vlac`` parser with one sub-parser per registered :class:`Command` (``args.command`` is the
    chosen Command)."""
    parser = argparse.ArgumentParser(
        prog="vlac",
        description="VLA-Corrector tools. Run 'vlac SUBCOMMAND --help' for a subcommand's options.",
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of user errors instead of one line")
    sub = parser.add_subparsers(title="subcommands", metavar="SUBCOMMAND")
    for command in COMMANDS.values():
        p = sub.add_parser(
            command.name,
            help=command.help,
            description=command.description or command.help,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        command.add_arguments(p)
        p.set_defaults(command=command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs ``vlac`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status: 0 success, 2 user
    error (one line on stderr) or bad usage (argparse's message), 130 interrupted."""
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else list(argv))
    except SystemExit as exc:  # --help, or a usage error already printed by argparse
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    command: Command | None = getattr(args, "command", None)
    if command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return command.run(args)
    except CliError as exc:
        if args.debug:
            raise
        print(f"vlac {command.name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vlac {command.name}: interrupted", file=sys.stderr)
        return 130


# ---------------------------------------------------------------------------------------------
# Option types


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def _float(low: float, low_open: bool, high: float | None = None) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        bad = value != value or value in (float("inf"), float("-inf"))
        bad = bad or (value <= low if low_open else value < low) or (high is not None and value >= high)
        if bad:
            interval = f"{'(' if low_open else '['}{low:g}, {'inf' if high is None else f'{high:g}'})"
            raise argparse.ArgumentTypeError(f"expected a number in {interval}, got {text!r}")
        return value

    return parse


def _int_list(text: str) -> list[int]:
    parts = [p for p in text.replace(" ", ",").split(",") if p]
    if not parts:
        raise argparse.ArgumentTypeError("expected a comma-separated list of integers >= 1")
    return [_positive_int(p) for p in parts]


def _episode_list(text: str) -> list[int]:
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected episode indices like 0,3,5-9, got {text!r}") from None
        if a < 0 or b < a:
            raise argparse.ArgumentTypeError(f"bad episode range {part!r}")
        out.extend(range(a, b + 1))
    if not out:
        raise argparse.ArgumentTypeError("expected at least one episode index")
    return out


def _load_callable(spec: str, option: str) -> Callable[..., Any]:
    """``MODULE:NAME`` (an importable module) or ``FILE.py:NAME``; ``NAME`` may be dotted
    (``module:adapter.latents``)."""
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise CliError(f"{option}: expected MODULE:FUNCTION or FILE.py:FUNCTION, got {spec!r}")
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise CliError(f"{option}: no such file: {path}")
        loader_spec = importlib.util.spec_from_file_location(f"_vlac_user_{path.stem}", path)
        if loader_spec is None or loader_spec.loader is None:
            raise CliError(f"{option}: cannot load {path}")
        module = importlib.util.module_from_spec(loader_spec)
        loader_spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise CliError(f"{option}: cannot import {module_name!r}: {exc}") from exc
    obj: Any = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise CliError(f"{option}: {module_name!r} has no attribute {attr!r}") from None
    if not callable(obj):
        raise CliError(f"{option}: {spec!r} is not callable")
    return obj  # type: ignore[no-any-return]


# ---------------------------------------------------------------------------------------------
# train-corrector

_TRAIN_DESCRIPTION = """\
Train the corrector MLP M(Z_t, a_t) -> Z_{t+k} - Z_t (docs/design.md section 5) on latent episodes.

Per sample, over the flattened L*D numbers p = M(Z_t, a_t), y = Z_{t+k} - Z_t:
    loss = mean((p - y)^2) + beta * (1 - cos(p, y))
AdamW, cosine learning-rate annealing to min-lr-ratio * lr, gradient-norm clipping, early stopping
on the validation loss (the best epoch's weights are kept). Train and validation sets are split by
episode. The defaults are the paper's settings.

Input, one of:
  --transitions FILE.npz   an episode file: arrays
                             latents        (F, L, D) float32  Z_t of every frame, episodes back to back
                             actions        (F, A)    float32  the action executed at that frame
                             episode_index  (F,)      int      the frame's episode (one contiguous run each,
                                                               frames in time order)
  --dataset ROOT --latents-module MODULE:FUNCTION
                           a local LeRobot dataset; FUNCTION(frame) -> (L, D) latents is called on every
                           frame (the dataset item dict, as the policy's preprocessor takes it), e.g. a
                           function that calls the policy adapter's latents(obs). --extract-only OUT.npz
                           writes the episodes in the --transitions format and stops.

Output (--out DIR): model.safetensors + config.json (vla_corrector.Corrector.load(DIR)), history.json
(per-epoch losses, cosines, learning rates, the settings), loss.png (loss curves).

Example:
  vlac train-corrector --transitions episodes.npz --k 10 --out runs/corrector
"""


def _add_train_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_argument_group("input")
    src.add_argument("--transitions", metavar="FILE.npz", help="episode file (format above)")
    src.add_argument("--dataset", metavar="ROOT", help="a local LeRobot dataset folder (with meta/info.json)")
    src.add_argument("--repo-id", metavar="ID", help="repo_id to open --dataset with (default: local/<folder name>)")
    src.add_argument(
        "--latents-module",
        metavar="MODULE:FUNCTION",
        help="with --dataset: the function frame -> (L, D) latents; MODULE is importable or a FILE.py; FUNCTION may be dotted",
    )
    src.add_argument(
        "--action-module",
        metavar="MODULE:FUNCTION",
        help="with --dataset: the function frame -> (A,) action (default: the frame's --action-key as float32); "
        "use it to map actions into the space the monitor and OGG see, e.g. the policy's normalised actions",
    )
    src.add_argument("--action-key", default="action", help="with --dataset: the frame key of the action (default: %(default)s)")
    src.add_argument("--episodes", type=_episode_list, metavar="LIST", help="with --dataset: only these episodes, e.g. 0,3,5-9")
    src.add_argument("--extract-only", metavar="OUT.npz", help="with --dataset: write the extracted episodes to OUT.npz and stop")

    data = p.add_argument_group("data")
    data.add_argument("--k", type=_positive_int, default=10, help="prediction interval k: targets Z_{t+k} - Z_t (default: %(default)s)")
    data.add_argument("--action-dims", type=_positive_int, metavar="A", help="use only the first A action dims (default: all)")
    data.add_argument(
        "--val-fraction",
        type=_float(0.0, True, 1.0),
        default=0.1,
        help="share of episodes held out for validation, at least 1 (default: %(default)s)",
    )
    data.add_argument("--seed", type=_nonneg_int, default=0, help="seed of the split, the initialisation and the shuffling (default: %(default)s)")

    model = p.add_argument_group("model")
    model.add_argument(
        "--widths",
        type=_int_list,
        default=[2048, 2048, 2048, 2048],
        metavar="W0,W1,...",
        help="residual block widths (default: 2048,2048,2048,2048, the paper's)",
    )
    model.add_argument("--action-embed-dim", type=_positive_int, default=256, metavar="EA", help="action embedding width (default: %(default)s)")

    opt = p.add_argument_group("optimisation")
    opt.add_argument("--epochs", type=_positive_int, default=30, help="maximum epochs (default: %(default)s)")
    opt.add_argument("--batch-size", type=_positive_int, default=512, help="training batch size (default: %(default)s)")
    opt.add_argument("--eval-batch-size", type=_positive_int, help="validation batch size (default: --batch-size)")
    opt.add_argument("--lr", type=_float(0.0, True), default=3e-4, help="AdamW learning rate (default: %(default)s)")
    opt.add_argument("--weight-decay", type=_float(0.0, False), default=1e-4, help="AdamW weight decay (default: %(default)s)")
    opt.add_argument(
        "--min-lr-ratio",
        type=_float(0.0, False),
        default=0.01,
        help="the cosine schedule ends at this times --lr (default: %(default)s)",
    )
    opt.add_argument(
        "--beta",
        type=_float(0.0, False),
        default=1.0,
        help="weight of the direction term 1 - cos against the element-mean MSE (default: %(default)s)",
    )
    opt.add_argument("--grad-clip", type=_float(0.0, False), default=1.0, help="gradient-norm clip, 0 = off (default: %(default)s)")
    opt.add_argument(
        "--patience",
        type=_nonneg_int,
        default=5,
        help="stop after this many epochs without a lower validation loss, 0 = never (default: %(default)s)",
    )

    run = p.add_argument_group("run")
    run.add_argument("--out", metavar="DIR", help="output folder (required unless --extract-only)")
    run.add_argument("--overwrite", action="store_true", help="replace an existing model in --out")
    run.add_argument("--device", default="cpu", help="torch device (default: %(default)s)")
    run.add_argument("--threads", type=_positive_int, help="torch CPU threads (default: torch's; 1 is best on a shared 2-core machine)")
    run.add_argument("--no-progress", action="store_true", help="no progress bars (shown only when stderr is a terminal)")


def _open_lerobot_dataset(root_text: str, repo_id: str | None) -> Any:
    root = Path(root_text)
    if not (root / "meta" / "info.json").is_file():
        raise CliError(f"--dataset: {root} is not a LeRobot dataset (no meta/info.json)")
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset  # type: ignore[import-untyped]
    except ImportError as exc:
        raise CliError("--dataset needs lerobot (`python -m pip install 'vla_corrector[lerobot]'` in this "
                       f"package's virtual environment): {exc}") from exc
    try:
        return LeRobotDataset(repo_id or f"local/{root.resolve().name}", root=root)
    except Exception as exc:  # a broken dataset folder: report it as the user's input problem
        raise CliError(f"--dataset: cannot open {root}: {type(exc).__name__}: {exc}") from exc


def _check_npz(path: str) -> None:
    """``CliError`` unless ``path`` (``--transitions``) is a file that is a zip archive, as ``.npz`` files
    are; otherwise the message says what the file is (numpy would try it as a pickle)."""
    if not Path(path).is_file():
        raise CliError(f"--transitions: no such file: {path}")
    from vla_corrector.convert import describe_file

    try:
        kind = describe_file(path)
    except OSError as exc:
        raise CliError(f"--transitions: cannot read {path}: {exc}") from None
    if kind != "a zip archive":
        raise CliError(
            f"--transitions: {path} is {kind}, not an .npz archive: expected the file of "
            "`vlac train-corrector --extract-only` (numpy.savez with latents, actions, episode_index)"
        )


def _run_train(args: argparse.Namespace) -> int:
    if (args.transitions is None) == (args.dataset is None):
        raise CliError("give exactly one input: --transitions FILE.npz or --dataset ROOT")
    if args.dataset is None:
        for flag, value in (("--latents-module", args.latents_module), ("--action-module", args.action_module),
                            ("--episodes", args.episodes), ("--extract-only", args.extract_only), ("--repo-id", args.repo_id)):
            if value is not None:
                raise CliError(f"{flag} needs --dataset")
    elif args.latents_module is None:
        raise CliError("--dataset needs --latents-module MODULE:FUNCTION (the function frame -> (L, D) latents)")
    if args.transitions is not None:
        _check_npz(args.transitions)
    out: Path | None = None
    if args.extract_only is None:
        if args.out is None:
            raise CliError("--out DIR is required")
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise CliError(f"--out: {out} exists and is not a folder")
        if (out / "model.safetensors").exists() and not args.overwrite:
            raise CliError(f"--out: {out / 'model.safetensors'} exists (pass --overwrite to replace it)")

    import numpy as np
    import torch

    from vla_corrector import train as tr
    from vla_corrector.model import save_corrector

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        device = torch.device(args.device)
    except RuntimeError as exc:
        raise CliError(f"--device: {exc}") from None
    # Progress bars on a terminal only: none written into a log.
    progress = not args.no_progress and sys.stderr.isatty()
    try:
        if args.dataset is not None:
            latents_fn = _load_callable(args.latents_module, "--latents-module")
            action_fn = _load_callable(args.action_module, "--action-module") if args.action_module else None
            dataset = _open_lerobot_dataset(args.dataset, args.repo_id)
            episodes = tr.extract_episodes(
                dataset, latents_fn, action_key=args.action_key, episodes=args.episodes, progress=progress, action_fn=action_fn
            )
            if args.extract_only is not None:
                tr.save_episodes_npz(args.extract_only, episodes)
                frames = sum(len(e) for e in episodes)
                _, tokens, dim = episodes[0].latents.shape
                print(
                    f"extracted {len(episodes)} episodes, {frames} frames, latents ({tokens}, {dim}), "
                    f"actions ({episodes[0].actions.shape[1]},) -> {args.extract_only}"
                )
                return 0
            latents = np.concatenate([e.latents for e in episodes])
            actions = np.concatenate([e.actions for e in episodes])
            episode_index = np.concatenate([np.full(len(e), e.index, dtype=np.int64) for e in episodes])
        else:
            latents, actions, episode_index = tr.load_episodes_npz(args.transitions)
        if args.action_dims is not None:
            if actions.ndim != 2 or args.action_dims > actions.shape[1]:
                raise CliError(f"--action-dims {args.action_dims}: the actions have shape {tuple(actions.shape)}")
            actions = actions[:, : args.action_dims]
        transitions = tr.Transitions.from_arrays(latents, actions, episode_index, args.k)
        train, val = transitions.split(args.val_fraction, args.seed)
        assert out is not None
        print(
            f"training on {len(train)} transitions from {len(train.episodes)} episodes, validating on {len(val)} from "
            f"{len(val.episodes)}: latents ({train.tokens}, {train.token_dim}), actions ({train.action_dim},), k = {train.k}",
            flush=True,
        )
        model, history = tr.train_corrector(
            train,
            val,
            widths=args.widths,
            action_embed_dim=args.action_embed_dim,
            k_step=args.k,
            epochs=args.epochs,
            batch_size=args.batch_size,
            eval_batch_size=args.eval_batch_size,
            lr=args.lr,
            weight_decay=args.weight_decay,
            min_lr_ratio=args.min_lr_ratio,
            beta=args.beta,
            grad_clip=args.grad_clip or None,
            patience=args.patience or None,
            seed=args.seed,
            device=device,
            progress=progress,
        )
    except (tr.DataError, tr.TrainingDiverged) as exc:
        raise CliError(str(exc)) from exc

    save_corrector(model, out, args.k)
    history.settings["source"] = str(args.transitions or args.dataset)
    history.save_json(out / "history.json")
    tr.plot_history(history, out / "loss.png")
    ran = len(history.epoch)
    stop = f"early stop after {ran}" if history.stopped_early else f"{ran}"
    b = history.best_epoch - 1
    print(
        f"best epoch {history.best_epoch} of {stop}: val loss {history.val_loss[b]:.6g} "
        f"(mse {history.val_mse[b]:.6g}), val cos {history.val_cos[b]:.4f}; "
        f"before training: val loss {history.initial_val_loss:.6g}, val cos {history.initial_val_cos:.4f}"
    )
    print(
        f"corrector: {model.num_parameters()} parameters, widths {model.widths}, action embed {model.action_embed_dim}; "
        f"{history.total_seconds:.1f} s"
    )
    print(f"wrote {out / 'model.safetensors'}, {out / 'config.json'}, {out / 'history.json'}, {out / 'loss.png'}")
    return 0


register(
    Command(
        name="train-corrector",
        help="train the corrector MLP on latent episodes (npz or a LeRobot dataset)",
        add_arguments=_add_train_arguments,
        run=_run_train,
        description=_TRAIN_DESCRIPTION,
    )
)


def _add_convert_arguments(parser: argparse.ArgumentParser) -> None:
    from vla_corrector import convert

    convert.add_arguments(parser)


def _run_convert(args: argparse.Namespace) -> int:
    from vla_corrector import convert

    return convert.run(args, prog="vlac convert")


register(
    Command(
        name="convert",
        help="convert an authors' corrector checkpoint (best_*.pt) into model.safetensors + config.json",
        add_arguments=_add_convert_arguments,
        run=_run_convert,
        description=(
            "Converts the authors' best_*.pt (state dict, model_cfg, train_cfg) into OUT_DIR/model.safetensors and "
            "OUT_DIR/config.json, the folder vla_corrector.Corrector.load reads. Needs torch. Keys no config holds are "
            "inferred from the tensor shapes (with a note); a missing, unexpected or misshaped tensor exits 2 naming it."
        ),
    )
)


def _register_experiments() -> None:
    """``vlac metaworld STAGE``: the MetaWorld pipeline (its own sub-commands, imported lazily)."""
    from vla_corrector.experiments.metaworld.cli import add_cli

    add_cli(register)


_register_experiments()


if __name__ == "__main__":
    sys.exit(main())
