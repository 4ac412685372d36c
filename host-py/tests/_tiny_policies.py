"""Helpers of test_lerobot.py: random correctors (Rust + the fixtures' torch reference from the same
weights), and independent re-runs of each policy's sampler with the reference OGG.

The reference loops call the policy's own stock pieces (``denoise_step`` / ``transformer``) in an
explicit loop written here, with ``fixtures/corrector_ref.py``'s ``guide_velocity`` / ``guide_x0``,
so they share neither the adapter's hook nor LeRobot's ``euler_integrate``.
"""

import sys
from pathlib import Path

import torch

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
if str(FIXTURES) not in sys.path:
    sys.path.insert(0, str(FIXTURES))

import corrector_ref  # noqa: E402  (the fixtures' torch reference)

import vla_corrector as vc  # noqa: E402


def make_corrector(folder, token_dim, action_dim, *, widths=(16, 16), embed=8, seed=0):
    """Random corrector weights (the format of docs/design.md section 5) in ``folder``; returns
    ``(vc.Corrector, torch reference model)`` with identical float32 weights."""
    cfg = {
        "token_dim": token_dim, "action_dim": action_dim, "action_embed_dim": embed,
        "widths": list(widths), "k_step": 1, "layer_norm_eps": 1e-5,
    }
    ref = corrector_ref.model_from_config(cfg)
    corrector_ref.init_for_fixtures(ref, torch.Generator().manual_seed(seed))
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    corrector_ref.write_safetensors(folder / "model.safetensors", corrector_ref.state_dict_f32(ref))
    (folder / "config.json").write_text(corrector_ref.config_json_text(cfg))
    ref.eval()
    return vc.Corrector.load(folder), ref


def smolvla_reference(policy, batch, noise, ref, z, target, action_dim, eta=1.0, apply_every=1, guided=True):
    """SmolVLA's sampler re-run step by step: prefix as ``VLAFlowMatching.sample_actions`` builds it,
    then ``for s: tau = 1 + s*dt; v = model.denoise_step(...); v = guide_velocity(v); x += dt*v``."""
    from lerobot.policies.smolvla.modeling_smolvla import make_att_2d_masks

    m = policy.model
    with torch.no_grad():
        images, img_masks = policy.prepare_images(batch)
        state = policy.prepare_state(batch)
        tokens = batch["observation.language.tokens"]
        masks = batch["observation.language.attention_mask"]
        prefix_embs, prefix_pad, prefix_att = m.embed_prefix(images, img_masks, tokens, masks, state=state)
        att_2d = make_att_2d_masks(prefix_pad, prefix_att)
        pos = torch.cumsum(prefix_pad, dim=1) - 1
        _, kv = m.vlm_with_expert.forward(
            attention_mask=att_2d, position_ids=pos, past_key_values=None,
            inputs_embeds=[prefix_embs, None], use_cache=m.config.use_cache,
        )

        def velocity(x, tt):
            return m.denoise_step(prefix_pad_masks=prefix_pad, past_key_values=kv, x_t=x, timestep=tt)

        x = _euler(velocity, noise, policy.config.num_steps, ref, z, target, action_dim, eta, apply_every, guided)
    return x[0, :, : policy.config.output_features["action"].shape[0]]


def pi05_reference(policy, batch, noise, ref, z, target, action_dim, eta=1.0, apply_every=1, guided=True):
    """pi05's (and pi0's) sampler re-run step by step (prefix as ``PI05Pytorch.sample_actions`` /
    ``PI0Pytorch.sample_actions`` build it; pi0's ``denoise_step`` also takes the padded state)."""
    from lerobot.policies.pi05.modeling_pi05 import make_att_2d_masks, prepare_attention_masks_4d

    m = policy.model
    with torch.no_grad():
        images, img_masks = policy._preprocess_images(batch)
        tokens = batch["observation.language.tokens"]
        masks = batch["observation.language.attention_mask"]
        prefix_embs, prefix_pad, prefix_att = m.embed_prefix(images, img_masks, tokens, masks)
        att_2d = make_att_2d_masks(prefix_pad, prefix_att)
        pos = torch.cumsum(prefix_pad, dim=1) - 1
        m.paligemma_with_expert.paligemma.model.language_model.config._attn_implementation = "eager"
        _, kv = m.paligemma_with_expert.forward(
            attention_mask=prepare_attention_masks_4d(att_2d), position_ids=pos, past_key_values=None,
            inputs_embeds=[prefix_embs, None], use_cache=True,
        )

        extra = {"state": policy.prepare_state(batch)} if policy.name == "pi0" else {}

        def velocity(x, tt):
            return m.denoise_step(prefix_pad_masks=prefix_pad, past_key_values=kv, x_t=x, timestep=tt, **extra)

        x = _euler(velocity, noise, policy.config.num_inference_steps, ref, z, target, action_dim, eta, apply_every, guided)
    return x[0, :, : policy.config.output_features["action"].shape[0]]


def _euler(velocity, noise, n, ref, z, target, action_dim, eta, apply_every, guided):
    z_t = torch.as_tensor(z)
    target_t = torch.as_tensor(target)
    dt = -1.0 / n
    x = noise.clone()
    for s in range(n):
        tt = torch.tensor(1.0 + s * dt, dtype=torch.float32).expand(x.shape[0])
        v = velocity(x, tt)
        if guided and s % apply_every == 0:
            v0, _ = corrector_ref.guide_velocity(v[0], x[0], float(tt[0]), ref, z_t, target_t, action_dim, eta)
            v = v0[None]
        x = x + dt * v
    return x


def xvla_reference(policy, batch, seed, ref, z, target, action_dim, eta=1.0, apply_every=1, guided=True):
    """X-VLA's ``generate_actions`` re-run step by step with ``guide_x0`` on the transformer's
    output (the clean-chunk prediction) at steps ``s % apply_every == 0``."""
    m = policy.model
    z_t = torch.as_tensor(z)
    target_t = torch.as_tensor(target)
    with torch.no_grad(), torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        inputs = policy._build_model_inputs(batch)
        enc = m.forward_vlm(inputs["input_ids"], inputs["image_input"], inputs["image_mask"])
        proprio = inputs["proprio"]
        steps = max(1, int(policy.config.num_denoising_steps))
        x1 = torch.randn(1, m.chunk_size, m.dim_action, dtype=torch.float32)
        action = torch.zeros_like(x1)
        for s, i in enumerate(range(steps, 0, -1)):
            t = torch.full((1,), i / steps, dtype=torch.float32)
            x_t = x1 * t.view(-1, 1, 1) + action * (1 - t).view(-1, 1, 1)
            proprio_m, x_t_m = m.action_space.preprocess(proprio, x_t)
            action = m.transformer(domain_id=inputs["domain_id"], action_with_noise=x_t_m, proprio=proprio_m, t=t, **enc)
            if guided and s % apply_every == 0:
                a0, _ = corrector_ref.guide_x0(action[0], ref, z_t, target_t, action_dim, eta)
                action = a0[None]
        out = m.action_space.postprocess(action)
    return out[0]


def rel_err(got, want):
    """``max |got - want| / max |want|`` (the golden files' tolerance measure)."""
    got = torch.as_tensor(got, dtype=torch.float64)
    want = torch.as_tensor(want, dtype=torch.float64)
    return float((got - want).abs().max() / want.abs().max().clamp_min(1e-30))
