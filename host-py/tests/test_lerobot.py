"""LeRobot adapters (vla_corrector.lerobot) on tiny random offline policies: SmolVLA, pi05, pi0
(velocity samplers) and X-VLA (x0 sampler).

For each policy: (a) unguided through the adapter == stock ``predict_action_chunk`` bit for bit;
(b) guided == an independent step-by-step re-run of the sampler with the fixtures' torch OGG
reference, within 1e-4 (max-norm relative), and the first action moves; (c) each guided update
changes only row 0, columns ``:A``, by what the reference predicts; the hook is gone afterwards;
(d) latents: documented shape, deterministic, the very tokens the model consumes; (e) ``to_env``
inverts the normalization; (f) bad inputs raise clear errors.
"""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the LeRobot adapters need torch")
pytest.importorskip("lerobot", reason="the LeRobot adapters need lerobot (host-py/requirements-lerobot.txt)")
pytest.importorskip("transformers", reason="the LeRobot adapters need transformers")

import _tiny_policies as tp  # noqa: E402

import vla_corrector as vc  # noqa: E402
from vla_corrector.lerobot import adapt, tiny_pi0, tiny_pi05, tiny_smolvla, tiny_xvla  # noqa: E402
from vla_corrector.lerobot.adapters import LeRobotFlowPolicy, XVLAChunkPolicy  # noqa: E402

torch.set_num_threads(1)

CAM = "observation.images.cam"
STATE_DIM, ACTION_DIM, CORR_A = 4, 4, 3
MEAN = torch.tensor([0.5, -1.0, 2.0, 0.0])
STD = torch.tensor([2.0, 0.5, 3.0, 1.5])
STATS = {
    "observation.state": {"mean": torch.zeros(STATE_DIM), "std": torch.ones(STATE_DIM) * 2.0},
    "action": {"mean": MEAN, "std": STD},
}
BUILDERS = {"smolvla": tiny_smolvla, "xvla": tiny_xvla, "pi05": tiny_pi05, "pi0": tiny_pi0}
IMAGE = {"smolvla": (3, 32, 32), "xvla": (3, 64, 64), "pi05": (3, 28, 28), "pi0": (3, 28, 28)}


class Built:
    def __init__(self, kind, tmp):
        self.kind = kind
        self.tiny = BUILDERS[kind](image_shape=IMAGE[kind], state_dim=STATE_DIM, action_dim=ACTION_DIM,
                                   dataset_stats=STATS, workdir=tmp / kind)
        self.adapter = adapt(self.tiny.policy, self.tiny.preprocessor, self.tiny.postprocessor)
        self.policy = self.tiny.policy
        gen = torch.Generator().manual_seed(7)
        self.obs = {
            CAM: torch.rand(IMAGE[kind], generator=gen),
            "observation.state": torch.randn(STATE_DIM, generator=gen),
            "task": "pick the cube",
        }
        self.z = self.adapter.latents(self.obs)
        self.corrector, self.ref = tp.make_corrector(tmp / f"{kind}-corrector", self.z.shape[1], CORR_A, seed=3)
        self.target = np.random.default_rng(5).standard_normal(self.z.shape).astype(np.float32)

    def guide(self, eta=1.0, apply_every=1, cls=vc.Guide):
        session = self.corrector.session(self.z, self.target)
        return cls(session=session, schedule=vc.OggSchedule(eta, apply_every), action_dim=CORR_A)


@pytest.fixture(scope="module", params=["smolvla", "pi05", "pi0", "xvla"])
def built(request, tmp_path_factory):
    return Built(request.param, tmp_path_factory.mktemp("lerobot"))


def _stock(b, batch, seed):
    """The stock LeRobot call for the same noise."""
    if b.kind == "xvla":
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return b.policy.predict_action_chunk(batch)[0]
    return b.policy.predict_action_chunk(batch, noise=b.adapter.noise(seed=seed))[0]


def _reference(b, batch, seed, guided=True, eta=1.0, apply_every=1):
    args = (b.ref, b.z, b.target, CORR_A, eta, apply_every, guided)
    if b.kind == "xvla":
        return tp.xvla_reference(b.policy, batch, seed, *args)
    noise = b.adapter.noise(seed=seed)
    fn = tp.smolvla_reference if b.kind == "smolvla" else tp.pi05_reference
    return fn(b.policy, batch, noise, *args)


# (a) ------------------------------------------------------------------------------------------


def test_unguided_is_the_stock_call(built):
    b = built
    got = b.adapter.predict_chunk(b.obs, None, seed=11)
    want = _stock(b, b.tiny.preprocessor(dict(b.obs)), 11)
    assert got.dtype == np.float32 and got.shape == (b.policy.config.chunk_size, ACTION_DIM)
    assert torch.equal(torch.from_numpy(got), want.to(torch.float32))
    # the reference loop without guidance reproduces the stock sampler too (it is a faithful re-run)
    ref = _reference(b, b.adapter.preprocess(b.obs), 11, guided=False)
    assert tp.rel_err(ref, want) < 1e-6


def test_fixed_noise_tensor(built):
    b = built
    if b.kind == "xvla":
        with pytest.raises(ValueError, match="seed"):
            b.adapter.predict_chunk(b.obs, noise=np.zeros((8, 8), np.float32))
        return
    x1 = b.adapter.noise(seed=2)
    a = b.adapter.predict_chunk(b.obs, noise=x1[0].numpy())
    c = b.adapter.predict_chunk(b.obs, seed=2)
    assert np.array_equal(a, c)
    with pytest.raises(ValueError, match="noise"):
        b.adapter.predict_chunk(b.obs, noise=np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="either"):
        b.adapter.predict_chunk(b.obs, noise=x1, seed=2)


# (b) ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("eta,apply_every", [(1.0, 1), (5.0, 2)])
def test_guided_matches_the_torch_reference(built, eta, apply_every):
    b = built
    guide = b.guide(eta, apply_every)
    got = b.adapter.predict_chunk(b.obs, guide, seed=11)
    plain = b.adapter.predict_chunk(b.obs, None, seed=11)
    want = _reference(b, b.adapter.preprocess(b.obs), 11, eta=eta, apply_every=apply_every)
    err = tp.rel_err(got, want)
    assert err < 1e-4, f"{b.kind}: guided chunk vs reference, rel err {err:.2e}"
    moved = np.abs(got[0, :CORR_A] - plain[0, :CORR_A]).max()
    assert moved > 1e-5, f"{b.kind}: guidance did not move the first action ({moved})"
    n = b.adapter.num_steps
    assert guide.updates == len(range(0, n, apply_every))
    assert all(np.isfinite(guide.losses))


# (c) ------------------------------------------------------------------------------------------


class RecordingGuide(vc.Guide):
    """Records every velocity / x0 update: (step, tau, before, after, x_tau)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.records = []

    def velocity(self, v, x_tau, tau, step):
        before = np.array(v, copy=True)
        loss = super().velocity(v, x_tau, tau, step)
        self.records.append((step, tau, before, np.array(v, copy=True), np.array(x_tau, copy=True), loss))
        return loss

    def x0(self, x0):
        before = np.array(x0, copy=True)
        loss = super().x0(x0)
        self.records.append((None, None, before, np.array(x0, copy=True), None, loss))
        return loss


def test_each_update_touches_only_row0_first_A(built):
    b = built
    apply_every = 2
    guide = b.guide(1.0, apply_every, cls=RecordingGuide)
    b.adapter.predict_chunk(b.obs, guide, seed=4)
    n = b.adapter.num_steps
    z, target = torch.from_numpy(b.z), torch.from_numpy(b.target)
    if b.kind == "xvla":
        assert len(guide.records) == len(range(0, n, apply_every))
    else:
        # the hook sees every Euler step, tau = 1 + s*dt in float32, and guides every apply_every-th
        assert [r[0] for r in guide.records] == list(range(n))
        taus = [float(torch.tensor(1.0 - s / n, dtype=torch.float32)) for s in range(n)]
        assert [r[1] for r in guide.records] == pytest.approx(taus, abs=1e-7)
    for step, tau, before, after, x_tau, loss in guide.records:
        assert before.shape == (b.policy.config.chunk_size, b.adapter.model_action_dim)
        diff = after != before
        if loss is None:
            assert not diff.any()
            continue
        mask = np.zeros_like(diff)
        mask[0, :CORR_A] = True
        assert not (diff & ~mask).any(), f"{b.kind} step {step}: entries outside row 0, :A changed"
        assert diff[0, :CORR_A].any()
        if x_tau is None:
            want, _ = tp.corrector_ref.guide_x0(torch.from_numpy(before), b.ref, z, target, CORR_A, 1.0)
        else:
            want, _ = tp.corrector_ref.guide_velocity(
                torch.from_numpy(before), torch.from_numpy(x_tau), tau, b.ref, z, target, CORR_A, 1.0)
        assert tp.rel_err(after, want) < 1e-5


def test_hook_removed_after_the_call_and_after_errors(built):
    b = built
    hooked = b.policy.model.transformer if b.kind == "xvla" else b.policy.model

    def hooks_left():
        if b.kind == "xvla":
            return len(hooked._forward_hooks)
        return int("denoise_step" in vars(hooked))

    b.adapter.predict_chunk(b.obs, b.guide(), seed=1)
    assert hooks_left() == 0

    class Boom(vc.Guide):
        def velocity(self, *a, **k):
            raise RuntimeError("boom")

        def x0(self, *a, **k):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        b.adapter.predict_chunk(b.obs, b.guide(cls=Boom), seed=1)
    assert hooks_left() == 0
    # and the stock call is unchanged afterwards
    assert np.array_equal(b.adapter.predict_chunk(b.obs, seed=1), _stock(b, b.adapter.preprocess(b.obs), 1).numpy())


# (d) ------------------------------------------------------------------------------------------


def test_latents_shape_deterministic_and_what_the_model_consumes(built):
    b = built
    z1 = b.adapter.latents(b.obs)
    z2 = b.adapter.latents(dict(b.obs))
    assert z1.dtype == np.float32 and z1.flags.c_contiguous
    assert np.array_equal(z1, z2)
    assert b.adapter.latent_shape == z1.shape
    batch = b.adapter.preprocess(b.obs)
    if b.kind == "smolvla":
        # (32/8)^2 patches, pixel shuffle 2 -> 4 tokens of the text width 32; the first L tokens of the
        # VLM prefix (no special image tokens in this config) are exactly these
        assert z1.shape == (4, 32)
        images, img_masks = b.policy.prepare_images(batch)
        prefix, _, _ = b.policy.model.embed_prefix(
            images, img_masks, batch["observation.language.tokens"],
            batch["observation.language.attention_mask"], state=b.policy.prepare_state(batch))
        assert torch.equal(torch.from_numpy(z1), prefix[0, : z1.shape[0]])
    elif b.kind in ("pi05", "pi0"):
        # (28/14)^2 = 4 SigLIP patches projected to the Gemma width: the first L tokens of the prefix
        assert z1.shape == (4, 32)
        images, img_masks = b.policy._preprocess_images(batch)
        prefix, _, _ = b.policy.model.embed_prefix(
            images, img_masks, batch["observation.language.tokens"], batch["observation.language.attention_mask"])
        tokens = prefix[0, : z1.shape[0]]
        if b.kind == "pi05":  # the paper's scaling of pi0.5 latents; LeRobot's prefix is unscaled
            tokens = tokens * torch.tensor(32**0.5, dtype=tokens.dtype)
        assert torch.equal(torch.from_numpy(z1), tokens)
    else:
        # 64/32 = 2 -> 2x2 spatial tokens + 1 temporal token, projection_dim 32
        assert z1.shape == (5, 32)
    other = dict(b.obs, **{CAM: torch.rand(IMAGE[b.kind], generator=torch.Generator().manual_seed(1))})
    assert not np.array_equal(b.adapter.latents(other), z1)


def test_latents_concatenate_cameras(tmp_path):
    keys = ("observation.images.top", "observation.images.wrist")
    t = tiny_xvla(image_keys=keys, image_shape=(3, 64, 64), state_dim=STATE_DIM, action_dim=ACTION_DIM,
                  workdir=tmp_path)
    ad = adapt(t.policy, t.preprocessor, t.postprocessor)
    gen = torch.Generator().manual_seed(0)
    a, c = torch.rand(3, 64, 64, generator=gen), torch.rand(3, 64, 64, generator=gen)
    obs = {keys[0]: a, keys[1]: c, "observation.state": torch.zeros(STATE_DIM), "task": "push"}
    z = ad.latents(obs)
    swapped = ad.latents(dict(obs, **{keys[0]: c, keys[1]: a}))
    assert z.shape == (10, 32)
    assert np.array_equal(z[:5], swapped[5:]) and np.array_equal(z[5:], swapped[:5])
    with pytest.raises(ValueError, match="observation.images.wrist"):
        ad.latents({k: v for k, v in obs.items() if k != keys[1]})


# (e) ------------------------------------------------------------------------------------------


def test_to_env_inverts_the_normalization(built):
    b = built
    chunk = b.adapter.predict_chunk(b.obs, seed=3)
    env = b.adapter.to_env(chunk[0])
    assert env.shape == (ACTION_DIM,) and env.dtype == np.float32
    np.testing.assert_allclose(env, chunk[0] * STD.numpy() + MEAN.numpy(), rtol=1e-6, atol=1e-6)
    # the preprocessor's normalizer maps the env action back to the sampler's output
    batch = b.tiny.preprocessor(dict(b.obs, action=torch.from_numpy(env)))
    np.testing.assert_allclose(batch["action"].reshape(-1).numpy(), chunk[0], rtol=1e-5, atol=1e-5)
    # and so does the adapter's normalized_action, the corrector's action at training time
    np.testing.assert_allclose(b.adapter.normalized_action(dict(b.obs, action=env)), chunk[0], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="'action'"):
        b.adapter.normalized_action(b.obs)


# (f) ------------------------------------------------------------------------------------------


def test_bad_inputs_raise_clear_errors(built, tmp_path):
    b = built
    with pytest.raises(ValueError, match=r"missing the camera.*observation\.images\.cam"):
        b.adapter.predict_chunk({k: v for k, v in b.obs.items() if k != CAM})
    with pytest.raises(ValueError, match="task"):
        b.adapter.latents({k: v for k, v in b.obs.items() if k != "task"})
    with pytest.raises(TypeError, match="mapping"):
        b.adapter.latents([1, 2, 3])
    with pytest.raises(ValueError, match=r"action: expected shape \(4,\)"):
        b.adapter.to_env(np.zeros(3, np.float32))
    # a corrector made for other latents
    d = b.z.shape[1]
    wrong_d, _ = tp.make_corrector(tmp_path / "wrong-d", d + 1, CORR_A)
    with pytest.raises(ValueError, match="token_dim"):
        b.adapter.check_corrector(wrong_d)
    with pytest.raises(ValueError):
        wrong_d.session(b.z, b.target)  # the core refuses the latents of this policy too
    wrong_a, _ = tp.make_corrector(tmp_path / "wrong-a", d, ACTION_DIM + 1)
    with pytest.raises(ValueError, match="action_dim"):
        b.adapter.check_corrector(wrong_a)
    b.adapter.check_corrector(b.corrector)
    too_wide = vc.Guide(session=wrong_a.session(b.z, b.target), action_dim=ACTION_DIM + 1)
    with pytest.raises(ValueError, match="action_dim"):
        b.adapter.predict_chunk(b.obs, too_wide, seed=0)
    with pytest.raises(TypeError, match="Guide"):
        b.adapter.predict_chunk(b.obs, object(), seed=0)


def test_adapter_kinds(built):
    b = built
    cls = XVLAChunkPolicy if b.kind == "xvla" else LeRobotFlowPolicy
    assert isinstance(b.adapter, cls) and b.adapter.supports_guidance
    from vla_corrector.policy import ChunkPolicy

    assert isinstance(b.adapter, ChunkPolicy)
    b.adapter.reset()
    with pytest.raises(ValueError, match="adapter"):
        adapt(object(), None, None)
