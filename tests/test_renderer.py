"""The mesh rasteriser against the geometry: an analytic ray-cylinder intersection, and
the reference ray marcher on a full phantom."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import load_params
from pipeline.phantom.anatomy import DS_MM, N_THETA, TEX_DS_MM, TEX_N_THETA, Anatomy, Stenosis, build_anatomy
from pipeline.phantom.camera import CameraModel, TipState, tip_pose
from pipeline.phantom.raymarch import RayMarcher
from pipeline.phantom.render import MAX_VIEW_MM, Scene, render
from schemas.vocab import OpeningShape, Organ

PARAMS = load_params("params.yaml")
CAMERA = CameraModel.from_fov(160, 128, PARAMS.phantom.fov_deg)
RADIUS_MM, LENGTH_MM = 10.0, 300.0


def _cylinder() -> Anatomy:
    """A straight tube of constant radius along world z (the stenosis lies beyond the view)."""
    n = int(LENGTH_MM / DS_MM) + 1
    s = np.arange(n) * DS_MM
    ones = np.ones((n, 1))
    radius = np.full((n, N_THETA), RADIUS_MM)
    stenosis = Stenosis(LENGTH_MM - 5, 2.0, OpeningShape.CIRCULAR, np.full(N_THETA, RADIUS_MM))
    return Anatomy(
        Organ.ESOPHAGUS,
        RADIUS_MM,
        LENGTH_MM,
        np.stack([0 * s, 0 * s, s], 1),
        ones * [0.0, 0.0, 1.0],
        ones * [1.0, 0.0, 0.0],
        ones * [0.0, 1.0, 0.0],
        radius,
        np.zeros_like(radius),
        np.zeros_like(radius),
        np.full((int(LENGTH_MM / TEX_DS_MM) + 1, TEX_N_THETA, 3), 0.7, np.float32),
        (),
        (),
        stenosis,
    )


def _analytic_depth(pose, rays_cam):
    """z-depth where each camera ray meets the cylinder x^2 + y^2 = R^2 (inf beyond the view)."""
    d = rays_cam @ pose.rotation.T
    o = pose.position
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[0] * d[:, 0] + o[1] * d[:, 1]
    c = o[0] ** 2 + o[1] ** 2 - RADIUS_MM**2
    t = (-b + np.sqrt(b * b - a * c)) / np.maximum(a, 1e-12)
    ahead = o[2] + t * d[:, 2] - o[2]
    return np.where(ahead <= MAX_VIEW_MM, t * rays_cam[:, 2], np.inf), o[2] + t * d[:, 2]


@pytest.mark.parametrize("state", [TipState(60.0), TipState(80.0, 25.0, -15.0), TipState(40.0, -50.0, 40.0, 70.0)])
def test_depth_and_arc_length_match_the_analytic_cylinder(state):
    anatomy = _cylinder()
    pose = tip_pose(state, anatomy, PARAMS.motors)
    hits = Scene(anatomy, CAMERA, PARAMS.phantom).hits(pose, state.s_mm)
    depth, s_hit = _analytic_depth(pose, CAMERA.rays)
    depth, s_hit = depth.reshape(hits.z.shape), s_hit.reshape(hits.z.shape)
    seen = np.isfinite(depth) & (s_hit < state.s_mm + MAX_VIEW_MM - 5)
    assert np.isfinite(hits.z[seen]).all(), "no holes: every ray that meets the wall in view has a hit"
    # A chord of 256 facets lies within R (1 - cos(pi / 256)) = 7.5e-5 R of the circle; a
    # ray that grazes the wall sees that gap stretched by 1 / cos of its incidence.
    np.testing.assert_allclose(hits.z[seen], depth[seen], rtol=1e-3)
    np.testing.assert_allclose(hits.s[seen], s_hit[seen], rtol=1e-4, atol=2e-3 * RADIUS_MM)
    render_depth = render(Scene(anatomy, CAMERA, PARAMS.phantom), pose, state.s_mm, 0).depth
    np.testing.assert_allclose(render_depth[seen], depth[seen], rtol=1e-3)


@pytest.mark.parametrize("organ", list(Organ))
def test_rasteriser_agrees_with_the_ray_marcher(organ):
    anatomy = build_anatomy(organ, OpeningShape.CRESCENT, 2, 1, PARAMS.phantom, np.random.default_rng(3))
    scene = Scene(anatomy, CAMERA, PARAMS.phantom)
    marcher = RayMarcher(scene)
    for state in (TipState(45.0, 10.0, -5.0), TipState(anatomy.stenosis.entry_mm - 12.0, -20.0, 15.0, 40.0)):
        pose = tip_pose(state, anatomy, PARAMS.motors)
        mesh, marched = scene.hits(pose, state.s_mm), marcher.hits(pose, state.s_mm)
        both = mesh.wall & marched.wall
        assert (mesh.wall == marched.wall).mean() > 0.995
        rel = np.abs(mesh.z[both] - marched.z[both]) / marched.z[both]
        # They differ where a ray grazes a fold's silhouette: the marcher crosses it between
        # two sampled planes, the mesh between two rows of facets.
        assert np.median(rel) < 1e-3 and (rel > 0.01).mean() < 0.05
        a = render(scene, pose, state.s_mm, 1)
        b = render(scene, pose, state.s_mm, 1, hits=marched)
        assert (a.instances == b.instances).mean() > 0.95  # the lumen's extent follows the deepest hit
        assert np.abs(a.rgb.astype(int) - b.rgb).mean() < 6.0  # of 255: exposure follows the depths
