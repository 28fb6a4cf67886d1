"""The tracers: Embree packets through the C API (``aobake.embree``) and embreex.

Answers are checked against a brute-force float64 ray/triangle oracle written here, and the
two tracers against each other on the same rays. CI runs this file (and the analytic and
occlusion-rule tests) once as it is and once with ``AOBAKE_TRACER=embreex``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

import aobake
from aobake import embree
from aobake.trace import Tracer

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "examples" / "spot" / "spot.obj"
FORCED = os.environ.get(embree.TRACER_ENV, "").lower() == embree.EMBREEX
BACKENDS = [embree.EMBREEX] + ([embree.PACKETS] if embree.availability().packets else [])


def _oracle(vertices, faces, origins, dirs):
    """Nearest hit per ray by testing every triangle in float64 (Moller-Trumbore), with how
    close the ray came to any triangle edge at that hit (barycentric margin) and the gap to
    the second-nearest hit, so that rays a float32 tracer may answer either way are known."""
    v = vertices[faces].astype(np.float64)  # (m, 3, 3)
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    k = len(origins)
    prim = np.full(k, -1)
    t_best = np.full(k, np.inf)
    t_second = np.full(k, np.inf)
    margin = np.full(k, np.inf)  # barycentric distance to an edge of any triangle crossed
    u_best = np.zeros(k)
    v_best = np.zeros(k)
    for f in range(len(faces)):
        p = np.cross(dirs, e2[f])
        det = p @ e1[f]
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = origins - v[f, 0]
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1[f])
        w = np.einsum("ij,ij->i", dirs, q) * inv
        t = (q @ e2[f]) * inv
        edge = np.minimum(np.minimum(u, w), 1.0 - u - w)
        near = ok & (t > 0) & (np.abs(edge) < 1e-4)
        margin[near] = np.minimum(margin[near], np.abs(edge[near]))
        hit = ok & (t > 1e-9) & (edge >= 0)
        closer = hit & (t < t_best)
        t_second = np.where(closer, t_best, np.where(hit, np.minimum(t_second, t), t_second))
        t_best = np.where(closer, t, t_best)
        prim = np.where(closer, f, prim)
        u_best = np.where(closer, u, u_best)
        v_best = np.where(closer, w, v_best)
    return prim, t_best, t_second, margin, u_best, v_best


@pytest.fixture(scope="module")
def scene():
    """A closed torus and a plate beneath it, with rays from the plate and from inside."""
    torus = trimesh.creation.torus(major_radius=0.6, minor_radius=0.25, major_sections=24, minor_sections=12)
    plate = trimesh.creation.box(extents=(2.0, 2.0, 0.05))
    plate.apply_translation((0, 0, -0.4))
    mesh = trimesh.util.concatenate([torus, plate])
    vertices = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    rng = np.random.default_rng(7)
    k = 6000
    origins = rng.uniform(-1.1, 1.1, (k, 3))
    dirs = rng.normal(size=(k, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    o32, d32 = origins.astype(np.float32), dirs.astype(np.float32)
    truth = _oracle(vertices, faces, o32.astype(np.float64), d32.astype(np.float64))
    return vertices, faces, o32, d32, truth


@pytest.mark.parametrize("backend", BACKENDS)
def test_answers_match_a_brute_force_oracle(scene, backend):
    vertices, faces, o, d, (prim, t, t2, margin, u, v) = scene
    tracer = Tracer(vertices, faces, backend=backend)
    assert tracer.backend == backend
    # Rays within 1e-4 (barycentric) of an edge, or with two hits within 1e-4 of each other,
    # may go either way in float32: they are left out, and they are few.
    two_close = np.isfinite(t2) & (t2 - np.where(np.isfinite(t), t, 0.0) < 1e-4)
    clear = (margin > 1e-4) & ~two_close
    assert clear.mean() > 0.95
    hits = prim >= 0
    assert 0.2 < hits.mean() < 0.8  # both answers occur
    occluded = tracer.occluded(o, d, np.inf)
    np.testing.assert_array_equal(occluded[clear], hits[clear])
    # A limit halfway to the hit: never occluded; just past it: always.
    half = np.where(hits, t * 0.5, 1.0)
    assert not tracer.occluded(o[clear & hits], d[clear & hits], half[clear & hits]).any()
    past = tracer.occluded(o[clear & hits], d[clear & hits], (t * 1.001)[clear & hits])
    assert past.all()
    h = tracer.intersect(o, d, np.inf)
    np.testing.assert_array_equal(h.prim[clear], prim[clear])
    sel = clear & hits
    np.testing.assert_allclose(h.t[sel], t[sel], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(h.u[sel], u[sel], atol=1e-4)
    np.testing.assert_allclose(h.v[sel], v[sel], atol=1e-4)
    assert np.all(np.isinf(h.t[~hits & clear]))
    dist = tracer.distance(o, d, np.inf)
    np.testing.assert_allclose(dist[sel], t[sel], rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(embree.PACKETS not in BACKENDS, reason="Embree packets not available here")
def test_packets_and_embreex_agree_on_a_bakes_rays(scene):
    """Every ray of the oracle scene, and cosine rays leaving spot's surface: the same
    occlusion answer and the same nearest triangle from both tracers."""
    vertices, faces, o, d, _ = scene
    mesh = trimesh.load(SPOT, force="mesh", process=False)
    sv, sf = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    rng = np.random.default_rng(3)
    k = 200_000
    f = rng.integers(0, len(sf), k)
    b = rng.dirichlet((1, 1, 1), k)
    p = np.einsum("ij,ijk->ik", b, sv[sf[f]])
    n = np.cross(sv[sf[f, 1]] - sv[sf[f, 0]], sv[sf[f, 2]] - sv[sf[f, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    w = rng.normal(size=(k, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w = np.where(np.einsum("ij,ij->i", w, n)[:, None] < 0, -w, w)
    for verts, tris, origins, dirs in ((vertices, faces, o, d),
                                       (sv, sf, (p + 1e-4 * n).astype(np.float32), w.astype(np.float32))):
        a = Tracer(verts, tris, backend=embree.PACKETS)
        e = Tracer(verts, tris, backend=embree.EMBREEX)
        np.testing.assert_array_equal(a.occluded(origins, dirs, np.inf), e.occluded(origins, dirs, np.inf))
        np.testing.assert_array_equal(a.occluded(origins, dirs, 0.1), e.occluded(origins, dirs, 0.1))
        np.testing.assert_array_equal(a.intersect(origins, dirs, np.inf).prim, e.intersect(origins, dirs, np.inf).prim)
        # Every packet width, not only the one this CPU's vectors chose.
        expected = e.occluded(origins, dirs, np.inf)
        limits = embree.tmax_lanes(np.inf, len(origins))
        for width in embree.WIDTHS:
            out = np.empty(len(origins), bool)
            embree.occluded_rays(a.scene_handle, width, *embree.new_packet(width), origins, dirs, limits, out)
            np.testing.assert_array_equal(out, expected)
            prim = np.empty(len(origins), np.int64)
            t, u, v = (np.empty(len(origins), np.float32) for _ in range(3))
            embree.intersect_rays(a.scene_handle, width, *embree.new_packet(width), origins, dirs, limits, prim, t,
                                  u, v)
            np.testing.assert_array_equal(prim, e.intersect(origins, dirs, np.inf).prim)


@pytest.mark.skipif(embree.PACKETS not in BACKENDS, reason="Embree packets not available here")
def test_fused_bake_gives_the_bytes_of_the_embreex_bake(monkeypatch):
    """The fused kernel (generate, trace in packets, accumulate) against the three steps
    apart through embreex: the same AO, bent normals and errors, bit for bit, on 1 and 2
    threads."""
    mesh = trimesh.load(SPOT, force="mesh", process=False)
    kw = {"res": 64, "samples": 32, "maps": ("ao", "bent")}
    packets = [aobake.bake(mesh, threads=t, **kw) for t in (1, 2)]
    assert packets[0].report["tracer"] == embree.PACKETS
    assert packets[0].report["thread_seconds"]["fused_thread_s"] > 0
    monkeypatch.setattr(embree, "availability", lambda: embree.Availability(embree.EMBREEX, "forced by a test"))
    plain = aobake.bake(mesh, threads=2, **kw)
    assert plain.report["tracer"] == embree.EMBREEX and plain.report["tracer_note"] == "forced by a test"
    for result in packets:
        for name in ("ao", "bent"):
            np.testing.assert_array_equal(result.images[name], plain.images[name])
        np.testing.assert_array_equal(result.error, plain.error)
    assert packets[0].report["rays_traced"] == plain.report["rays_traced"]


@pytest.mark.skipif(embree.PACKETS not in BACKENDS, reason="Embree packets not available here")
def test_origin_steps_kernel_gives_the_numpy_steps():
    """``accumulate.point_steps`` on a packet scene (one kernel: probes in packets, then the
    crossed ones' hits) against ``trace.origin_steps`` through the Python calls, bit for bit,
    on a square with a copy GAP above half of it: there every step is shortened, and must
    leave the origin between the two surfaces; elsewhere it is the full ``offset_step``."""
    from aobake.geometry import face_normals, unit_or_zero
    from aobake.methods.rays import accumulate
    from aobake.trace import PROBE_START, offset_step, origin_steps

    gap = 4e-6
    square = np.array([[-0.9, -0.9, 0.5], [0.9, -0.9, 0.5], [0.9, 0.9, 0.5], [-0.9, 0.9, 0.5]])
    half = square * [0.5, 1.0, 1.0] + [0.45, 0.0, gap]
    positions = np.vstack([square, half])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    normals = np.tile([0.0, 0.0, 1.0], (len(positions), 1))
    fn = unit_or_zero(face_normals(positions, faces))
    tracer = Tracer(positions, faces, backend=embree.PACKETS)
    rng = np.random.default_rng(5)
    k = 4001
    face = rng.integers(0, 2, k)
    bary = rng.random((k, 3))
    bary /= bary.sum(axis=1, keepdims=True)
    got = accumulate.point_steps(tracer, face, bary, positions, faces, normals, fn)
    points, geometric = np.empty((k, 3)), np.empty((k, 3))
    accumulate._points_and_normals(face, bary, positions, faces, normals, fn, points, geometric)
    want = origin_steps(tracer, points, geometric)
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    full = offset_step(points)
    under = points[:, 0] > 0.01  # well inside the covered half, clear of its edge
    assert under.sum() > 1000 and (~under).sum() > 1000
    assert np.all((got[under] < gap) & (got[under] > PROBE_START * full[under]))
    assert np.array_equal(got[points[:, 0] < -0.01], full[points[:, 0] < -0.01])


def test_tracer_choice_follows_availability():
    tracer = Tracer(np.eye(3), np.array([[0, 1, 2]]))
    assert tracer.backend == (embree.EMBREEX if FORCED else BACKENDS[-1])
    if tracer.backend == embree.PACKETS:
        assert embree.availability().width in embree.WIDTHS
    if FORCED:
        assert embree.availability().note == f"{embree.TRACER_ENV}=embreex"


def test_missing_or_broken_library_falls_back_with_a_reason(monkeypatch, tmp_path):
    monkeypatch.delenv(embree.TRACER_ENV, raising=False)
    monkeypatch.setattr(embree, "find_library", lambda: None)
    a = embree._probe()
    assert a.name == embree.EMBREEX and "not found" in a.note
    junk = tmp_path / "libembree4.so.4"
    junk.write_bytes(b"not a library")
    monkeypatch.setattr(embree, "find_library", lambda: junk)
    a = embree._probe()
    assert a.name == embree.EMBREEX and a.note.startswith("could not load libembree4.so.4")
    monkeypatch.setenv(embree.TRACER_ENV, "embreex")
    assert embree._probe() == embree.Availability(embree.EMBREEX, "AOBAKE_TRACER=embreex")


@pytest.mark.skipif(embree.PACKETS not in BACKENDS, reason="Embree packets not available here")
def test_a_library_that_answers_wrongly_is_not_used(monkeypatch):
    """The start-up check traces known rays: a library whose packets answered wrongly (here,
    a check that sees every ray miss) is refused, with the reason."""
    library = embree._STATE["library"]
    for width in embree.WIDTHS:
        assert embree._self_test(library, width) is None

    class SilentOcclusion:
        """The real library, but rtcOccluded16 leaves the packet as it was (every ray open)."""

        def __getattr__(self, name):
            return (lambda *args: None) if name == "rtcOccluded16" else getattr(library.lib, name)

    broken = SimpleNamespace(lib=SilentOcclusion(), device=library.device, check=library.check)
    assert embree._self_test(broken, 16) == "rtcOccluded16 answered wrongly"
    monkeypatch.delenv(embree.TRACER_ENV, raising=False)
    monkeypatch.setattr(embree, "_self_test", lambda lib, width: "rtcIntersect16 answered wrongly")
    a = embree._probe()
    assert a.name == embree.EMBREEX and a.note.endswith("failed its check (rtcIntersect16 answered wrongly)")


@pytest.mark.skipif(embree.PACKETS not in BACKENDS, reason="Embree packets not available here")
def test_scenes_are_released_once_and_empty_scenes_answer_miss():
    s = embree.PacketScene(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32))
    o = np.zeros((20, 3), np.float32)
    d = np.tile(np.array([0, 0, 1], np.float32), (20, 1))
    assert not s.occluded(o, d, embree.tmax_lanes(np.inf, 20)).any()
    prim, t, _, _ = s.intersect(o, d, embree.tmax_lanes(np.inf, 20))
    assert (prim == -1).all() and np.isinf(t).all()
    s.close()
    assert s.handle == 0
    s.close()


def test_forced_fallback_bakes_and_says_so(tmp_path):
    """A whole CLI bake with the fallback forced: the report and the summary name it."""
    env = {**os.environ, embree.TRACER_ENV: "embreex"}
    run = subprocess.run([sys.executable, "-m", "aobake", str(SPOT), "--res", "32", "--samples", "8", "--out-dir",
                          str(tmp_path)], env=env, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    report = json.loads((tmp_path / "spot_bake.json").read_text())
    assert report["tracer"] == "embreex" and report["tracer_note"] == "AOBAKE_TRACER=embreex"
    assert "tracer: embreex, not Embree packets: AOBAKE_TRACER=embreex" in run.stderr
