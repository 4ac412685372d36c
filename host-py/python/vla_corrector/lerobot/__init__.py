"""LeRobot adapters: wrap a stock LeRobot flow-matching policy (SmolVLA, pi05, pi0: velocity
samplers; X-VLA: an x0 sampler) as the executor's ``ChunkPolicy``, with Online Gradient Guidance
hooked into the stock sampler for guided calls only, and the policy's own image tokens as the
latents ``Z_t``. :mod:`vla_corrector.lerobot.tiny` builds tiny random policies offline.

Needs ``lerobot`` (``requirements-lerobot.txt``); ``import vla_corrector`` alone does not import it.
"""

from vla_corrector.lerobot.adapters import LeRobotChunkPolicy, LeRobotFlowPolicy, XVLAChunkPolicy, adapt
from vla_corrector.lerobot.tiny import TinyPolicy, tiny_pi0, tiny_pi05, tiny_smolvla, tiny_xvla

__all__ = [
    "LeRobotChunkPolicy",
    "LeRobotFlowPolicy",
    "TinyPolicy",
    "XVLAChunkPolicy",
    "adapt",
    "tiny_pi0",
    "tiny_pi05",
    "tiny_smolvla",
    "tiny_xvla",
]
