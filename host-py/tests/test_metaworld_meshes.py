"""The renderer's coarser meshes (EnvConfig.mesh_faces, experiments/metaworld/meshes.py): fewer faces in
a copy only, the physics unchanged, frames close to the full meshes' (and following every moved part),
and the option kept out of the keys of runs from before it."""

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="the MetaWorld experiment needs metaworld (requirements-lerobot.txt)")
pytest.importorskip("fast_simplification", reason="coarse meshes need fast-simplification (requirements-lerobot.txt)")

from vla_corrector.experiments.metaworld.collect import CollectConfig  # noqa: E402
from vla_corrector.experiments.metaworld.env import EnvConfig, MetaWorldEnv, rendering_available  # noqa: E402
from vla_corrector.experiments.metaworld.evaluate import EvalCell, cell_to_dict  # noqa: E402
from vla_corrector.experiments.metaworld.meshes import render_model, simplify_mesh  # noqa: E402

needs_gl = pytest.mark.skipif(not rendering_available()[0], reason=f"no OpenGL context: {rendering_available()[1]}")


def sphere(n=40):
    """A UV sphere: ``2 n (n - 1)`` faces."""
    theta, phi = np.meshgrid(np.linspace(0, np.pi, n + 1)[1:-1], np.linspace(0, 2 * np.pi, n, endpoint=False),
                             indexing="ij")
    points = np.c_[np.sin(theta).ravel() * np.cos(phi).ravel(), np.sin(theta).ravel() * np.sin(phi).ravel(),
                   np.cos(theta).ravel()]
    points = np.vstack([points, [0, 0, 1], [0, 0, -1]])
    top, bottom, faces = len(points) - 2, len(points) - 1, []
    ring = lambda i, j: i * n + j % n  # noqa: E731
    for j in range(n):
        faces += [(top, ring(0, j), ring(0, j + 1)), (bottom, ring(n - 2, j + 1), ring(n - 2, j))]
        for i in range(n - 2):
            faces += [(ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)), (ring(i, j), ring(i + 1, j + 1), ring(i, j + 1))]
    return points, np.array(faces, np.int64)


def test_simplify_mesh_keeps_the_shape_with_fewer_faces():
    points, faces = sphere()
    p2, f2, normals = simplify_mesh(points, faces, 300)
    assert len(f2) <= 330 and len(p2) < len(points)
    assert f2.min() >= 0 and f2.max() < len(p2)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-9)
    # Still the unit sphere: every vertex near radius 1, every outward normal along its vertex.
    np.testing.assert_allclose(np.linalg.norm(p2, axis=1), 1.0, atol=0.05)
    assert np.min(np.sum(normals * p2, axis=1) / np.linalg.norm(p2, axis=1)) > 0.9
    with pytest.raises(ValueError, match="not more than max_faces"):
        simplify_mesh(points, faces, len(faces))
    with pytest.raises(ValueError, match="max_faces"):
        simplify_mesh(points, faces, 0)


def test_configs_check_the_option_and_keep_the_old_keys():
    for bad in (0, 99, 1.5, True, "1000"):
        with pytest.raises(ValueError, match="mesh_faces"):
            EnvConfig("push-v3", mesh_faces=bad)
        with pytest.raises(ValueError, match="mesh_faces"):
            CollectConfig(tasks=("push-v3",), mesh_faces=bad)
    assert "mesh_faces" not in EnvConfig("push-v3").to_dict()
    assert EnvConfig("push-v3", mesh_faces=1000).to_dict()["mesh_faces"] == 1000
    full, coarse = CollectConfig(tasks=("push-v3",)), CollectConfig(tasks=("push-v3",), mesh_faces=1000)
    assert "mesh_faces" not in full.params()["config"] and "mesh_faces" not in full.params()["env"]
    assert coarse.params()["config"]["mesh_faces"] == coarse.params()["env"]["mesh_faces"] == 1000
    cell = EvalCell(task="push-v3", horizon=10, variant="open_loop", seeds=(1,), policy_dir="p", corrector_dir="",
                    preset=None)
    assert "mesh_faces" not in cell_to_dict(cell)
    assert cell_to_dict(EvalCell(**{**cell_to_dict(cell), "seeds": (1,), "mesh_faces": 1000}))["mesh_faces"] == 1000


@needs_gl
def test_render_model_simplifies_a_copy_and_reports_it():
    with MetaWorldEnv(EnvConfig("plate-slide-v3", render=False)) as env:
        model = env.inner.model
        before = (model.mesh_facenum.copy(), model.mesh_vert.copy(), model.mesh_face.copy())
        coarse, report = render_model(model, 1000)
        assert all(np.array_equal(a, b) for a, b in zip(before, (model.mesh_facenum, model.mesh_vert, model.mesh_face)))
        assert report.faces_before == int(model.mesh_facenum.sum()) > 60_000
        assert report.faces_after == int(coarse.mesh_facenum.sum()) < 20_000
        assert len(report.simplified) >= 10 and all(after <= 1100 < before for _, before, after in report.simplified)
        assert np.all(coarse.mesh_vertnum <= model.mesh_vertnum) and np.all(coarse.mesh_normalnum <= model.mesh_normalnum)
        for i in range(coarse.nmesh):  # faces index the mesh's own (new) vertices and normals
            f = coarse.mesh_face[coarse.mesh_faceadr[i]: coarse.mesh_faceadr[i] + coarse.mesh_facenum[i]]
            assert f.min() >= 0 and f.max() < coarse.mesh_vertnum[i]
        with pytest.raises(ValueError, match="max_faces"):
            render_model(model, 0)


@needs_gl
@pytest.mark.parametrize("task", ["plate-slide-v3", "shelf-place-v3"])
def test_coarse_frames_match_the_full_ones_and_the_physics_is_the_same(task):
    """Expert episodes side by side: equal raw observations at every step (the physics never sees the
    coarse meshes), and frames within a few grey levels of the full meshes' (shelf-place moves its shelf
    body and goal at reset, which the coarse renderer must follow)."""
    full = MetaWorldEnv(EnvConfig(task, episode_length=60))
    coarse = MetaWorldEnv(EnvConfig(task, episode_length=60, mesh_faces=1000))
    try:
        assert full.mesh_report is None and coarse.mesh_report is not None
        diffs, moved = [], []
        for seed in (1_000_000, 1_000_001):
            full.reset(seed)
            coarse.reset(seed)
            first = full.frame.astype(np.int16)
            for step in range(60):
                a, b = full.frame.astype(np.int16), coarse.frame.astype(np.int16)
                diffs.append(np.abs(a - b).mean())
                moved.append(np.abs(a - first).mean())
                np.testing.assert_array_equal(full.raw_obs, coarse.raw_obs)
                action = full.expert_action()
                full.step(action)
                coarse.step(action)
        assert np.max(diffs) < 3.0 and np.mean(diffs) < 2.0, (np.max(diffs), np.mean(diffs))
        assert np.max(moved) > 3 * np.max(diffs)  # the scene changes far more than the meshes do
        assert np.max(diffs) > 0  # and the option is really on
    finally:
        full.close()
        coarse.close()


@needs_gl
def test_the_render_benchmark_times_every_setting():
    from vla_corrector.experiments.metaworld.env import benchmark

    out = benchmark("plate-slide-v3", image_size=32, frames=10, steps=20)
    assert set(out) == {"shadows_msaa4_ms", "shadows_msaa0_ms", "noshadows_msaa4_ms", "noshadows_msaa0_ms",
                        "noshadows_msaa0_faces2000_ms", "noshadows_msaa0_faces1000_ms", "noshadows_msaa0_faces500_ms",
                        "physics_steps_per_s"}
    assert all(v > 0 for v in out.values())
