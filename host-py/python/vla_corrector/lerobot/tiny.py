"""Tiny, random, offline LeRobot flow-matching policies (SmolVLA, X-VLA, pi05) for tests and for
training a small policy from scratch (the MetaWorld experiment).

Nothing is downloaded: every builder writes what the stock LeRobot code would fetch from the hub
(a VLM config, a tokenizer, an image/text processor) into a local folder, and points the stock
LeRobot config at that folder. The policies are the stock LeRobot classes (``SmolVLAPolicy``,
``XVLAPolicy``, ``PI05Policy``) with random weights; the pre/post processors are the stock LeRobot
pipelines (``make_smolvla_pre_post_processors``, ``make_xvla_pre_post_processors``; for pi05 the
stock steps of ``make_pi05_pre_post_processors`` in its order, with the local tokenizer, because the
stock factory hard-codes the hub tokenizer ``google/paligemma-3b-pt-224``).

Every builder returns a :class:`TinyPolicy` (policy, preprocessor, postprocessor, the folder).
Normalization: state and action use ``MEAN_STD`` (``x_n = (x - mean) / std``, inverted by the
postprocessor as ``x = x_n * std + mean``) with the given ``dataset_stats`` (default: mean 0,
std 1, min -1, max 1, q01 -1, q99 1 for every state/action dim, i.e. the identity).
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

#: Words of the default tiny vocabulary (MetaWorld task names and LeRobot's task prompts split on
#: spaces and punctuation). Unknown words map to ``<unk>``.
DEFAULT_WORDS: tuple[str, ...] = (
    "a", "the", "to", "and", "of", "on", "in", "into", "with", "from", "at", "up", "down", "off", "out",
    "pick", "place", "push", "pull", "reach", "open", "close", "press", "turn", "slide", "insert", "grasp",
    "lift", "put", "move", "sweep", "hammer", "assemble", "disassemble", "drawer", "door", "window",
    "button", "cube", "block", "puck", "peg", "handle", "lever", "faucet", "box", "bin", "shelf", "wall",
    "goal", "top", "side", "coffee", "plate", "stick", "basketball", "soccer", "dial", "nut", "hole",
    "task", "state", "action", ":", ",", ";", ".", "-", "_",
)

CAMERA = "observation.images.cam"
STATE = "observation.state"
ACTION = "action"


def _module(name: str) -> Any:
    """``importlib.import_module(name)`` (typed as ``Any``: LeRobot and transformers are used
    through their runtime API only)."""
    return importlib.import_module(name)


_LAYER_NOTICE = "Reducing the number of VLM layers to "


@contextlib.contextmanager
def _without_layer_notice() -> Iterator[None]:
    """Drops the line ``Reducing the number of VLM layers to N ...`` that LeRobot's SmolVLM prints
    (``print``, to stdout) for every SmolVLA built with ``num_vlm_layers``, as the tiny ones are: once
    per policy and per worker, it says what the caller asked for. Anything else printed meanwhile is
    passed on to stdout."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            yield
    finally:
        rest = [line for line in captured.getvalue().splitlines(keepends=True) if not line.startswith(_LAYER_NOTICE)]
        sys.stdout.write("".join(rest))


@dataclass
class TinyPolicy:
    """A built policy: the stock LeRobot ``policy`` (``PreTrainedPolicy``), its ``preprocessor``
    (observation dict -> model batch) and ``postprocessor`` (normalized action -> env action)
    pipelines, and ``folder``, the local directory holding the tokenizer / VLM config it was
    built from (kept: the config refers to it, e.g. ``vlm_model_name`` or ``tokenizer_name``)."""

    policy: Any
    preprocessor: Any
    postprocessor: Any
    folder: Path
    kind: str


def default_stats(state_dim: int, action_dim: int) -> dict[str, dict[str, torch.Tensor]]:
    """Identity normalization statistics for ``observation.state`` and ``action``: mean 0, std 1,
    min/q01 -1, max/q99 1 (MEAN_STD, MIN_MAX and QUANTILES all map ``x`` to ``x``)."""

    def one(n: int) -> dict[str, torch.Tensor]:
        return {
            "mean": torch.zeros(n), "std": torch.ones(n), "min": -torch.ones(n), "max": torch.ones(n),
            "q01": -torch.ones(n), "q99": torch.ones(n),
        }

    return {STATE: one(state_dim), ACTION: one(action_dim)}


def _features(
    image_keys: Sequence[str], image_shape: tuple[int, int, int], state_dim: int, action_dim: int
) -> tuple[dict[str, Any], dict[str, Any]]:
    """LeRobot ``input_features`` / ``output_features`` for cameras ``image_keys`` (each
    ``image_shape`` = (3, H, W), float in [0, 1]), a ``state_dim`` state and an ``action_dim`` action."""
    types = _module("lerobot.configs.types")
    pf, ft = types.PolicyFeature, types.FeatureType
    if not image_keys:
        raise ValueError("image_keys: at least one camera is required")
    for key in image_keys:
        if not key.startswith("observation.images."):
            raise ValueError(f"image key {key!r}: expected 'observation.images.<name>'")
    if len(image_shape) != 3 or image_shape[0] != 3:
        raise ValueError(f"image_shape: expected (3, H, W), got {image_shape!r}")
    if state_dim < 1 or action_dim < 1:
        raise ValueError(f"state_dim and action_dim must be >= 1, got {state_dim}, {action_dim}")
    inputs: dict[str, Any] = {key: pf(type=ft.VISUAL, shape=tuple(image_shape)) for key in image_keys}
    inputs[STATE] = pf(type=ft.STATE, shape=(state_dim,))
    outputs: dict[str, Any] = {ACTION: pf(type=ft.ACTION, shape=(action_dim,))}
    return inputs, outputs


def _norm_map() -> dict[str, Any]:
    """Images as given (IDENTITY), state and action ``MEAN_STD``."""
    nm = _module("lerobot.configs.types").NormalizationMode
    return {"VISUAL": nm.IDENTITY, "STATE": nm.MEAN_STD, "ACTION": nm.MEAN_STD}


def write_word_tokenizer(
    folder: Path,
    words: Sequence[str] = DEFAULT_WORDS,
    specials: Sequence[str] = ("<pad>", "<unk>", "<s>", "</s>"),
    extra_special_tokens: Mapping[str, str] | None = None,
) -> Any:
    """Writes a whitespace/punctuation-split WordLevel tokenizer (``tokenizer.json`` +
    ``tokenizer_config.json``) to ``folder`` and returns it (a ``PreTrainedTokenizerFast``).

    Ids: ``specials`` first (``<pad>`` = 0, ``<unk>`` = 1, ...), then ``words``. ``extra_special_tokens``
    become tokenizer attributes (``tokenizer.<name>`` and ``tokenizer.<name>_id``), as SmolVLM's
    ``fake_image_token`` / ``global_image_token`` / ``image_token``."""
    tokenizers = _module("tokenizers")
    transformers = _module("transformers")
    vocab: dict[str, int] = {}
    for w in [*specials, *(extra_special_tokens or {}).values(), *words]:
        vocab.setdefault(w, len(vocab))
    tk = tokenizers.Tokenizer(tokenizers.models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tk.pre_tokenizer = tokenizers.pre_tokenizers.Whitespace()
    tok = transformers.PreTrainedTokenizerFast(
        tokenizer_object=tk, pad_token="<pad>", unk_token="<unk>", bos_token="<s>", eos_token="</s>",
        extra_special_tokens=dict(extra_special_tokens or {}),
    )
    folder.mkdir(parents=True, exist_ok=True)
    tok.save_pretrained(str(folder))
    return tok


def _folder(workdir: str | Path | None, prefix: str) -> Path:
    if workdir is None:
        return Path(tempfile.mkdtemp(prefix=prefix))
    path = Path(workdir)
    path.mkdir(parents=True, exist_ok=True)
    return path


# --------------------------------------------------------------------------------------------
# SmolVLA


def write_tiny_smolvlm(
    folder: Path,
    *,
    image_size: int = 32,
    patch_size: int = 8,
    scale_factor: int = 2,
    vision_width: int = 32,
    text_width: int = 32,
    text_layers: int = 4,
    words: Sequence[str] = DEFAULT_WORDS,
) -> int:
    """Writes a tiny SmolVLM (``config.json``: a ``SmolVLMConfig`` with a small llama text model and
    a small SigLIP vision tower), its WordLevel tokenizer (with SmolVLM's special tokens
    ``<fake_token_around_image>``, ``<global-img>``, ``<image>``) and a ``SmolVLMProcessor`` to
    ``folder``, loadable by ``AutoConfig`` / ``AutoProcessor`` / ``AutoTokenizer``.

    Returns the image tokens per camera after the connector:
    ``(image_size / patch_size)^2 / scale_factor^2``."""
    transformers = _module("transformers")
    side = image_size // patch_size
    if image_size % patch_size or side % scale_factor:
        raise ValueError(
            f"image_size {image_size} must be a multiple of patch_size {patch_size}, and the patch grid "
            f"{side} a multiple of scale_factor {scale_factor}"
        )
    specials = {
        "fake_image_token": "<fake_token_around_image>",
        "global_image_token": "<global-img>",
        "image_token": "<image>",
        "end_of_utterance_token": "<end_of_utterance>",
        "video_token": "<video>",
    }
    tok = write_word_tokenizer(folder, words, extra_special_tokens=specials)
    vocab_size = len(tok.get_vocab())
    heads = max(1, text_width // 16)
    cfg = transformers.SmolVLMConfig(
        vision_config={
            "hidden_size": vision_width, "intermediate_size": 2 * vision_width, "num_hidden_layers": 1,
            "num_attention_heads": max(1, vision_width // 16), "image_size": image_size, "patch_size": patch_size,
        },
        text_config={
            "model_type": "llama", "hidden_size": text_width, "intermediate_size": 2 * text_width,
            "num_hidden_layers": text_layers, "num_attention_heads": heads, "num_key_value_heads": 1,
            "head_dim": text_width // heads, "vocab_size": vocab_size, "max_position_embeddings": 512,
        },
        scale_factor=scale_factor,
        image_token_id=tok.convert_tokens_to_ids("<image>"),
        vocab_size=vocab_size,
    )
    cfg.save_pretrained(str(folder))
    tokens = side * side // (scale_factor * scale_factor)
    processor = transformers.SmolVLMProcessor(
        image_processor=transformers.SmolVLMImageProcessor(
            do_resize=False, do_image_splitting=False, size={"longest_edge": image_size},
            max_image_size={"longest_edge": image_size},
        ),
        tokenizer=tok,
        video_processor=transformers.SmolVLMVideoProcessor(),
        image_seq_len=tokens,
    )
    processor.save_pretrained(str(folder))
    return tokens


def tiny_smolvla(
    *,
    image_keys: Sequence[str] = (CAMERA,),
    image_shape: tuple[int, int, int] = (3, 32, 32),
    state_dim: int = 4,
    action_dim: int = 4,
    chunk_size: int = 8,
    n_action_steps: int | None = None,
    num_steps: int = 4,
    max_state_dim: int = 8,
    max_action_dim: int = 8,
    dataset_stats: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
    workdir: str | Path | None = None,
    seed: int = 0,
    words: Sequence[str] = DEFAULT_WORDS,
    vision_width: int = 32,
    text_width: int = 32,
    patch_size: int = 8,
    **config_overrides: Any,
) -> TinyPolicy:
    """A random ``SmolVLAPolicy`` (about 0.15M parameters at the default widths) and the stock SmolVLA
    pipelines.

    The VLM is :func:`write_tiny_smolvlm` at ``image_size = image_shape[1]`` (square images; the
    policy resizes-with-pad every camera to that size) with ``vision_width``, ``text_width`` (the
    latents' ``D``) and ``patch_size``; ``num_vlm_layers = 4``; ``max_*_dim``
    are the padded widths of state / action inside the model (the sampler works on
    ``(chunk_size, max_action_dim)``). Weights are drawn after ``torch.manual_seed(seed)``."""
    cfg_mod = _module("lerobot.policies.smolvla.configuration_smolvla")
    model_mod = _module("lerobot.policies.smolvla.modeling_smolvla")
    proc_mod = _module("lerobot.policies.smolvla.processor_smolvla")
    if image_shape[1] != image_shape[2]:
        raise ValueError(f"image_shape: the tiny SmolVLM wants square images, got {image_shape!r}")
    if action_dim > max_action_dim or state_dim > max_state_dim:
        raise ValueError("action_dim/state_dim must not exceed max_action_dim/max_state_dim")
    folder = _folder(workdir, "tiny-smolvla-")
    write_tiny_smolvlm(folder / "vlm", image_size=image_shape[1], patch_size=patch_size, vision_width=vision_width,
                       text_width=text_width, words=words)
    inputs, outputs = _features(image_keys, image_shape, state_dim, action_dim)
    config = cfg_mod.SmolVLAConfig(
        vlm_model_name=str(folder / "vlm"),
        load_vlm_weights=False,
        num_vlm_layers=4,
        input_features=inputs,
        output_features=outputs,
        normalization_mapping=_norm_map(),
        chunk_size=chunk_size,
        n_action_steps=n_action_steps or chunk_size,
        num_steps=num_steps,
        max_state_dim=max_state_dim,
        max_action_dim=max_action_dim,
        resize_imgs_with_padding=(image_shape[2], image_shape[1]),
        tokenizer_max_length=32,
        device="cpu",
        **config_overrides,
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        with _without_layer_notice():
            policy = model_mod.SmolVLAPolicy(config)
    policy.eval()
    stats = dataset_stats if dataset_stats is not None else default_stats(state_dim, action_dim)
    pre, post = proc_mod.make_smolvla_pre_post_processors(config, dict(stats))
    return TinyPolicy(policy, pre, post, folder, "smolvla")


# --------------------------------------------------------------------------------------------
# X-VLA


def tiny_florence_config(vocab_size: int, projection_dim: int = 32) -> dict[str, Any]:
    """A tiny Florence-2 config (native ``transformers`` format) for ``XVLAConfig.florence_config``:
    DaViT depths [1, 1, 1, 1] with widths [8, 16, 24, 32] (strides 4, 2, 2, 2: an ``H x W`` image
    gives ``(H/32)(W/32)`` spatial tokens + 1 temporal token of ``projection_dim``), a one-layer
    BART encoder of width ``projection_dim``."""
    return {
        "vision_config": {
            "depths": [1, 1, 1, 1], "embed_dim": [8, 16, 24, 32], "num_heads": [1, 1, 1, 1],
            "num_groups": [1, 1, 1, 1], "projection_dim": projection_dim, "window_size": 2,
            "drop_path_rate": 0.0, "max_position_embeddings": 16,
        },
        "text_config": {
            "vocab_size": vocab_size, "d_model": projection_dim, "encoder_layers": 1, "decoder_layers": 1,
            "encoder_attention_heads": 2, "decoder_attention_heads": 2, "encoder_ffn_dim": 2 * projection_dim,
            "decoder_ffn_dim": 2 * projection_dim, "max_position_embeddings": 128,
        },
        "pad_token_id": 0, "bos_token_id": 2, "eos_token_id": 3,
    }


def tiny_xvla(
    *,
    image_keys: Sequence[str] = (CAMERA,),
    image_shape: tuple[int, int, int] = (3, 64, 64),
    state_dim: int = 4,
    action_dim: int = 4,
    chunk_size: int = 8,
    n_action_steps: int | None = None,
    num_steps: int = 4,
    max_state_dim: int = 8,
    max_action_dim: int = 8,
    dataset_stats: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
    workdir: str | Path | None = None,
    seed: int = 0,
    words: Sequence[str] = DEFAULT_WORDS,
    **config_overrides: Any,
) -> TinyPolicy:
    """A random ``XVLAPolicy`` (about 0.2M parameters; ``hidden_size = 64``, ``depth = 2``,
    ``action_mode = "auto"``: the model works on ``max_action_dim`` and trims to ``action_dim``)
    with :func:`tiny_florence_config`, a local WordLevel tokenizer, and the stock X-VLA pipelines
    (``make_xvla_pre_post_processors``). ``num_steps`` is ``num_denoising_steps``."""
    cfg_mod = _module("lerobot.policies.xvla.configuration_xvla")
    model_mod = _module("lerobot.policies.xvla.modeling_xvla")
    proc_mod = _module("lerobot.policies.xvla.processor_xvla")
    if action_dim > max_action_dim or state_dim > max_state_dim:
        raise ValueError("action_dim/state_dim must not exceed max_action_dim/max_state_dim")
    folder = _folder(workdir, "tiny-xvla-")
    tok = write_word_tokenizer(folder / "tokenizer", words)
    inputs, outputs = _features(image_keys, image_shape, state_dim, action_dim)
    config = cfg_mod.XVLAConfig(
        florence_config=tiny_florence_config(len(tok.get_vocab())),
        tokenizer_name=str(folder / "tokenizer"),
        tokenizer_max_length=16,
        hidden_size=64,
        depth=2,
        num_heads=2,
        len_soft_prompts=4,
        num_domains=2,
        max_len_seq=128,
        action_mode="auto",
        max_action_dim=max_action_dim,
        max_state_dim=max_state_dim,
        input_features=inputs,
        output_features=outputs,
        normalization_mapping=_norm_map(),
        chunk_size=chunk_size,
        n_action_steps=n_action_steps or chunk_size,
        num_denoising_steps=num_steps,
        device="cpu",
        **config_overrides,
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        policy = model_mod.XVLAPolicy(config)
    policy.eval()
    stats = dataset_stats if dataset_stats is not None else default_stats(state_dim, action_dim)
    pre, post = proc_mod.make_xvla_pre_post_processors(config, dict(stats))
    return TinyPolicy(policy, pre, post, folder, "xvla")



# --------------------------------------------------------------------------------------------
# pi05

#: Extra words of pi05's prompt ``"Task: <task>, State: <256-bin ids>;\nAction: "``.
PI05_PROMPT_WORDS: tuple[str, ...] = ("Task", "State", "Action", *(str(i) for i in range(256)))


def _tiny_paligemma_with_expert(
    modeling: Any, width: int, depth: int, image_size: int, patch_size: int, vocab_size: int, expert_adarms: bool
) -> Any:
    """A stock ``PaliGemmaWithExpertModel`` instance with tiny text / expert / vision configs.

    ``PaliGemmaWithExpertModel.__init__`` always builds the So400m SigLIP tower (27 layers of 1152,
    about 400M parameters) and a 257152-token vocabulary, and ``PI05Pytorch.__init__`` takes the
    Gemma sizes from ``get_gemma_config``, which knows only ``gemma_300m`` and ``gemma_2b``. So the
    constructor's steps are run here with small values (same config fields, same classes, same
    ``to_bfloat16_for_selected_params("float32")`` and ``_set_requires_grad()`` calls), on an
    instance made with ``__new__``: no LeRobot code is changed or patched, and every forward
    method used at inference (``embed_image``, ``forward``) is the stock one. ``expert_adarms``:
    pi05's expert uses adaptive RMSNorm on the time embedding (``use_adarms=[False, True]``), pi0's
    does not (``[False, False]``)."""
    transformers = _module("transformers")
    pi_gemma = _module("lerobot.policies.pi_gemma")
    heads, head_dim = 2, width // 2
    vlm_hf = transformers.models.auto.CONFIG_MAPPING["paligemma"](
        vision_config={
            "model_type": "siglip_vision_model", "hidden_size": width, "intermediate_size": 2 * width,
            "num_hidden_layers": 1, "num_attention_heads": 2, "image_size": image_size,
            "patch_size": patch_size, "projection_dim": width, "projector_hidden_act": "gelu_fast",
            "vision_use_head": False,
        },
        text_config={
            "model_type": "gemma", "hidden_size": width, "intermediate_size": 2 * width,
            "num_attention_heads": heads, "head_dim": head_dim, "num_hidden_layers": depth,
            "num_key_value_heads": 1, "hidden_activation": "gelu_pytorch_tanh", "vocab_size": vocab_size,
        },
        image_token_index=vocab_size - 1,
        projection_dim=width,
        vocab_size=vocab_size,
    )
    vlm_hf.text_config.use_adarms = False
    vlm_hf.text_config.adarms_cond_dim = None
    vlm_hf.text_config.dtype = "float32"
    vlm_hf.vision_config.dtype = "float32"
    expert_hf = transformers.models.auto.CONFIG_MAPPING["gemma"](
        head_dim=head_dim, hidden_size=width, intermediate_size=2 * width, num_attention_heads=heads,
        num_hidden_layers=depth, num_key_value_heads=1, vocab_size=vocab_size,
        hidden_activation="gelu_pytorch_tanh", dtype="float32", use_adarms=expert_adarms,
        adarms_cond_dim=width if expert_adarms else None,
    )
    pwe = modeling.PaliGemmaWithExpertModel.__new__(modeling.PaliGemmaWithExpertModel)
    torch.nn.Module.__init__(pwe)
    pwe.freeze_vision_encoder = False
    pwe.train_expert_only = False
    pwe.paligemma = pi_gemma.PaliGemmaForConditionalGenerationWithPiGemma(config=vlm_hf)
    pwe.gemma_expert = pi_gemma.PiGemmaForCausalLM(config=expert_hf)
    pwe.gemma_expert.model.embed_tokens = None
    pwe.to_bfloat16_for_selected_params("float32")
    pwe._set_requires_grad()  # noqa: SLF001
    return pwe


def tiny_pi05(
    *,
    image_keys: Sequence[str] = (CAMERA,),
    image_shape: tuple[int, int, int] = (3, 28, 28),
    state_dim: int = 4,
    action_dim: int = 4,
    chunk_size: int = 8,
    n_action_steps: int | None = None,
    num_steps: int = 4,
    max_state_dim: int = 8,
    max_action_dim: int = 8,
    width: int = 32,
    depth: int = 2,
    patch_size: int = 14,
    dataset_stats: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
    workdir: str | Path | None = None,
    seed: int = 0,
    words: Sequence[str] = DEFAULT_WORDS,
    **config_overrides: Any,
) -> TinyPolicy:
    """A random ``PI05Policy`` (about 0.1M parameters: Gemma and expert of width ``width`` and
    ``depth`` layers, a one-layer SigLIP of width ``width`` at ``image_shape[1]`` pixels with
    ``patch_size`` patches, so ``(H/patch)^2`` image tokens per camera), built as
    :func:`_tiny_paligemma_with_expert` explains: ``PI05Policy``/``PI05Pytorch`` instances made with
    ``__new__`` and filled exactly as their constructors do, with the tiny backbone. The config keeps
    the stock variant names (``from_pretrained`` of a saved tiny policy would build the full-size
    model; reload one with this builder and ``load_state_dict``).

    Pipelines: the steps of ``make_pi05_pre_post_processors`` in its order (rename, batch, relative
    actions (off), normalize, ``Pi05PrepareStateTokenizerProcessorStep``, tokenizer, device /
    unnormalize, absolute actions, cpu), with the tokenizer a local WordLevel one (the stock factory
    hard-codes ``google/paligemma-3b-pt-224`` from the hub)."""
    return _tiny_pi(
        "pi05", image_keys=image_keys, image_shape=image_shape, state_dim=state_dim, action_dim=action_dim,
        chunk_size=chunk_size, n_action_steps=n_action_steps, num_steps=num_steps, max_state_dim=max_state_dim,
        max_action_dim=max_action_dim, width=width, depth=depth, patch_size=patch_size,
        dataset_stats=dataset_stats, workdir=workdir, seed=seed, words=words, config_overrides=config_overrides,
    )


def tiny_pi0(
    *,
    image_keys: Sequence[str] = (CAMERA,),
    image_shape: tuple[int, int, int] = (3, 28, 28),
    state_dim: int = 4,
    action_dim: int = 4,
    chunk_size: int = 8,
    n_action_steps: int | None = None,
    num_steps: int = 4,
    max_state_dim: int = 8,
    max_action_dim: int = 8,
    width: int = 32,
    depth: int = 2,
    patch_size: int = 14,
    dataset_stats: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
    workdir: str | Path | None = None,
    seed: int = 0,
    words: Sequence[str] = DEFAULT_WORDS,
    **config_overrides: Any,
) -> TinyPolicy:
    """A random ``PI0Policy``, built as :func:`tiny_pi05` (pi0 has a ``state_proj`` token in the
    suffix and no adaptive RMSNorm); pipelines: the steps of ``make_pi0_pre_post_processors`` in
    its order (rename, batch, ``Pi0NewLineProcessor``, tokenizer, device, relative actions (off),
    normalize / unnormalize, absolute actions, cpu) with the local tokenizer."""
    return _tiny_pi(
        "pi0", image_keys=image_keys, image_shape=image_shape, state_dim=state_dim, action_dim=action_dim,
        chunk_size=chunk_size, n_action_steps=n_action_steps, num_steps=num_steps, max_state_dim=max_state_dim,
        max_action_dim=max_action_dim, width=width, depth=depth, patch_size=patch_size,
        dataset_stats=dataset_stats, workdir=workdir, seed=seed, words=words, config_overrides=config_overrides,
    )


def _tiny_pi(
    kind: str,
    *,
    image_keys: Sequence[str],
    image_shape: tuple[int, int, int],
    state_dim: int,
    action_dim: int,
    chunk_size: int,
    n_action_steps: int | None,
    num_steps: int,
    max_state_dim: int,
    max_action_dim: int,
    width: int,
    depth: int,
    patch_size: int,
    dataset_stats: Mapping[str, Mapping[str, torch.Tensor]] | None,
    workdir: str | Path | None,
    seed: int,
    words: Sequence[str],
    config_overrides: Mapping[str, Any],
) -> TinyPolicy:
    """:func:`tiny_pi05` (``kind = "pi05"``) and :func:`tiny_pi0` (``"pi0"``)."""
    cfg_mod = _module(f"lerobot.policies.{kind}.configuration_{kind}")
    modeling = _module(f"lerobot.policies.{kind}.modeling_{kind}")
    proc_mod = _module(f"lerobot.policies.{kind}.processor_{kind}")
    processor = _module("lerobot.processor")
    pretrained = _module("lerobot.policies.pretrained")
    is_pi05 = kind == "pi05"
    if image_shape[1] != image_shape[2] or image_shape[1] % patch_size:
        raise ValueError(f"image_shape: {kind} wants square images, a multiple of patch_size {patch_size}; got {image_shape!r}")
    if action_dim > max_action_dim or state_dim > max_state_dim:
        raise ValueError("action_dim/state_dim must not exceed max_action_dim/max_state_dim")
    folder = _folder(workdir, f"tiny-{kind}-")
    tok = write_word_tokenizer(folder / "tokenizer", [*words, *PI05_PROMPT_WORDS])
    vocab_size = len(tok.get_vocab()) + 1  # + the (unused) image token id
    inputs, outputs = _features(image_keys, image_shape, state_dim, action_dim)
    config_cls = cfg_mod.PI05Config if is_pi05 else cfg_mod.PI0Config
    config = config_cls(
        input_features=inputs,
        output_features=outputs,
        normalization_mapping=_norm_map(),
        chunk_size=chunk_size,
        n_action_steps=n_action_steps or chunk_size,
        num_inference_steps=num_steps,
        max_state_dim=max_state_dim,
        max_action_dim=max_action_dim,
        image_resolution=(image_shape[1], image_shape[2]),
        tokenizer_max_length=48,
        dtype="float32",
        device="cpu",
        **dict(config_overrides),
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        pwe = _tiny_paligemma_with_expert(modeling, width, depth, image_shape[1], patch_size, vocab_size, is_pi05)
        model_cls = modeling.PI05Pytorch if is_pi05 else modeling.PI0Pytorch
        model = model_cls.__new__(model_cls)
        torch.nn.Module.__init__(model)
        model.config = config
        model.rtc_processor = None
        model.paligemma_with_expert = pwe
        model.action_in_proj = torch.nn.Linear(max_action_dim, width)
        model.action_out_proj = torch.nn.Linear(width, max_action_dim)
        if is_pi05:
            model.time_mlp_in = torch.nn.Linear(width, width)
            model.time_mlp_out = torch.nn.Linear(width, width)
        else:
            model.state_proj = torch.nn.Linear(max_state_dim, width)
            model.action_time_mlp_in = torch.nn.Linear(2 * width, width)
            model.action_time_mlp_out = torch.nn.Linear(width, width)
        model.gradient_checkpointing_enabled = False
    policy_cls = modeling.PI05Policy if is_pi05 else modeling.PI0Policy
    policy = policy_cls.__new__(policy_cls)
    pretrained.PreTrainedPolicy.__init__(policy, config)
    config.validate_features()
    policy.config = config
    policy.init_rtc_processor()
    model.rtc_processor = policy.rtc_processor
    policy.model = model
    model.to(config.device)
    policy.reset()
    policy.eval()

    stats = dataset_stats if dataset_stats is not None else default_stats(state_dim, action_dim)
    steps = processor.make_default_policy_processor_steps(config, dict(stats))
    relative = processor.RelativeActionsProcessorStep(
        enabled=config.use_relative_actions,
        exclude_joints=getattr(config, "relative_exclude_joints", []),
        action_names=getattr(config, "action_feature_names", None),
    )
    tokenizer = processor.TokenizerProcessorStep(
        tokenizer_name=str(folder / "tokenizer"), max_length=config.tokenizer_max_length,
        padding_side="right", padding="max_length",
    )
    if is_pi05:
        input_steps = [
            steps.rename_observations, steps.add_batch_dim, relative, steps.normalize,
            proc_mod.Pi05PrepareStateTokenizerProcessorStep(max_state_dim=config.max_state_dim),
            tokenizer, steps.to_device,
        ]
    else:
        input_steps = [
            steps.rename_observations, steps.add_batch_dim, proc_mod.Pi0NewLineProcessor(), tokenizer,
            steps.to_device, relative, steps.normalize,
        ]
    pre, post = processor.make_policy_processor_pipelines(
        input_steps=input_steps,
        output_steps=[
            steps.unnormalize,
            processor.AbsoluteActionsProcessorStep(enabled=config.use_relative_actions, relative_step=relative),
            steps.to_cpu,
        ],
    )
    return TinyPolicy(policy, pre, post, folder, kind)
