"""Visual latents ``Z_t`` (``L`` tokens of ``D`` dims) from a LeRobot policy's own vision path.

Each extractor takes the stock policy and a *preprocessed* batch (the policy's preprocessor
pipeline applied to one observation, batch size 1) and returns a float32 tensor ``(1, L, D)``:
the per-token image features exactly as the policy feeds them to its language model / action
head, cameras in ``config.image_features`` order, concatenated along ``L``. Cameras the policy
pads in itself (``empty_camera_*``, mask false) are left out. Images go through the policy's own
image preparation (resize-with-pad, value range) first, so training latents (from dataset frames)
and evaluation latents (from env observations) are the same function of the pixels.

- SmolVLA (``SmolVLAPolicy``): ``prepare_images`` (resize-with-pad to
  ``resize_imgs_with_padding``, ``[0, 1] -> [-1, 1]``), then
  ``model.vlm_with_expert.embed_image`` (SigLIP ``vision_model(...).last_hidden_state`` followed
  by SmolVLM's ``connector``: pixel shuffle + linear projection to the text width ``D``), then
  ``* sqrt(D)``, as ``VLAFlowMatching.embed_prefix`` does before concatenating the image tokens
  into the VLM prefix (``modeling_smolvla.py``, ``img_emb = img_emb * torch.tensor(img_emb_dim**0.5)``).
  ``L = cameras * (image_size/patch)^2 / scale_factor^2``, ``D`` = the text hidden size.
- pi05 / pi0 (``PI05Policy`` / ``PI0Policy``): ``_preprocess_images`` (resize-with-pad to
  ``image_resolution``, ``[0, 1] -> [-1, 1]``), then ``model.paligemma_with_expert.embed_image``
  (``get_image_features(...).pooler_output``: SigLIP ``last_hidden_state`` through PaliGemma's
  ``multi_modal_projector`` to the Gemma width ``D``). pi05's latents are these tokens ``* sqrt(D)``,
  the paper's convention for pi0.5 (issue 7: "per-token, pi05 scaled by sqrt(D)"), which the
  authors' pi0.5 correctors were trained on; pi0's are the tokens unscaled. Note that LeRobot 0.6.1's
  ``embed_prefix`` puts both into the Gemma prefix unscaled (the normalizer line of
  ``PiGemmaModel.forward`` is commented out), so pi05's ``Z_t`` is ``sqrt(D)`` times the prefix tokens.
- X-VLA (``XVLAPolicy``): ``_prepare_images`` (optional resize-with-pad, views stacked with a
  validity mask), then per valid view ``model.vlm.get_image_features(img).pooler_output`` (DaViT
  features through Florence-2's ``multi_modal_projector``: spatial tokens + one temporal token,
  LayerNorm-ed, width ``D = projection_dim``), as ``XVLAModel.forward_vlm`` computes them (the first
  view's tokens go into the Florence encoder, the others straight to the action transformer).
"""

from __future__ import annotations

from typing import Any

import torch


def _concat(tokens: list[torch.Tensor]) -> torch.Tensor:
    if not tokens:
        raise ValueError("no camera image in the batch")
    return torch.cat([t.to(torch.float32) for t in tokens], dim=1)


@torch.no_grad()
def smolvla_image_tokens(policy: Any, batch: dict[str, Any]) -> torch.Tensor:
    """SmolVLA: ``sqrt(D) * connector(SigLIP(img))`` per camera, ``(1, L, D)`` (see module doc)."""
    images, masks = policy.prepare_images(batch)
    vlm = policy.model.vlm_with_expert
    out: list[torch.Tensor] = []
    for img, mask in zip(images, masks, strict=True):
        if not bool(mask.all()):
            continue  # a camera SmolVLA pads in itself (empty_cameras)
        emb = vlm.embed_image(img)
        emb = emb * torch.tensor(emb.shape[-1] ** 0.5, dtype=emb.dtype, device=emb.device)
        out.append(emb)
    return _concat(out)


@torch.no_grad()
def paligemma_image_tokens(policy: Any, batch: dict[str, Any]) -> torch.Tensor:
    """pi0: ``multi_modal_projector(SigLIP(img))`` per camera, ``(1, L, D)``, unscaled as LeRobot
    0.6.1 feeds them to Gemma (see module doc)."""
    images, masks = policy._preprocess_images(batch)  # noqa: SLF001 - the policy's own image path
    pwe = policy.model.paligemma_with_expert
    out = [pwe.embed_image(img) for img, mask in zip(images, masks, strict=True) if bool(mask.all())]
    return _concat(out)


@torch.no_grad()
def pi05_image_tokens(policy: Any, batch: dict[str, Any]) -> torch.Tensor:
    """pi05: ``sqrt(D) * multi_modal_projector(SigLIP(img))`` per camera, ``(1, L, D)`` (the paper's
    scaling; see module doc)."""
    tokens = paligemma_image_tokens(policy, batch)
    return tokens * torch.tensor(tokens.shape[-1] ** 0.5, dtype=tokens.dtype)


@torch.no_grad()
def xvla_image_tokens(policy: Any, batch: dict[str, Any]) -> torch.Tensor:
    """X-VLA: Florence-2 ``get_image_features(img).pooler_output`` per valid view, ``(1, L, D)``."""
    images, mask = policy._prepare_images(batch)  # noqa: SLF001 - the policy's own image path
    model = policy.model
    dtype = model._get_target_dtype()  # noqa: SLF001
    out = [
        model.vlm.get_image_features(images[:, v].to(dtype=dtype)).pooler_output
        for v in range(images.shape[1])
        if bool(mask[:, v].all())
    ]
    return _concat(out)
