"""Tracking on rendered frames against the renderer's ground truth; calibration fits and round trips."""
from __future__ import annotations

import numpy as np
import pytest

from microbot.vision.calibration import (
    CameraCalibration,
    RigCalibration,
    calibrate_view,
    find_marks,
)
from microbot.vision.render import FrameRenderer, RenderConfig, rig_renderers
from microbot.vision.tracking import Detection, TrackerConfig, fuse, locate, track


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform([-0.010, -0.010, -0.0048], [0.010, 0.010, 0.0048], size=(n, 3))
    axis = rng.normal(size=(n, 3))
    return pos, axis / np.linalg.norm(axis, axis=1, keepdims=True)


def test_tracking_error_below_one_pixel_on_rendered_frames():
    cal = RigCalibration.ideal()
    renderers = rig_renderers(cal, seed=3)
    errs = []
    for p, a in zip(*_random_poses(30)):
        for r in renderers.values():
            det = track(r.render(p, a))
            assert det.ok, det.reason
            errs.append(np.linalg.norm(det.uv - r.centroid_px(p)))
    assert np.mean(errs) <= 1.0 and np.max(errs) < 2.0, (np.mean(errs), np.max(errs))


def test_fused_position_error_in_metres():
    cal = RigCalibration.ideal()
    renderers = rig_renderers(cal, seed=5)
    for p, a in zip(*_random_poses(10, seed=1)):
        fix = locate({v: r.render(p, a) for v, r in renderers.items()}, cal)
        assert fix.ok, fix.reason
        assert np.linalg.norm(fix.position - p) < 2 * cal.top.metres_per_pixel


def test_uneven_light_and_heavier_noise_still_track():
    cfg = RenderConfig(vignette=0.45, gradient=0.25, noise_std=6.0, blur_sigma_px=1.8)
    cal = CameraCalibration.ideal("top")
    r = FrameRenderer("top", cal, config=cfg, seed=2)
    errs = [np.linalg.norm(track(r.render(p, a)).uv - r.centroid_px(p)) for p, a in zip(*_random_poses(10, 4))]
    assert np.mean(errs) <= 1.0


def test_lost_when_no_mr_or_two_mrs_never_a_guess():
    r = FrameRenderer("top", CameraCalibration.ideal("top"), seed=0)
    empty = r.render([0.5, 0.5, 0.0])  # far outside the view: only the corner marks remain
    det = track(empty)
    assert not det.ok and "no MR-sized blob" in det.reason and np.isnan(det.u)
    a = r.render([-0.004, 0.0, 0.0]).astype(np.int16)
    b = r.render([0.004, 0.0, 0.0]).astype(np.int16)
    two = np.minimum(a, b).astype(np.uint8)
    det2 = track(two)
    assert not det2.ok and "ambiguous" in det2.reason


def test_mr_cut_off_by_the_image_edge_is_a_loss():
    cal = CameraCalibration.ideal("top")
    r = FrameRenderer("top", cal, seed=0)
    edge_x = cal.to_world(np.array([0.0, 400.0]))[0]  # world x of the image's left edge
    det = track(r.render([edge_x + 0.0001, 0.0, 0.0], [1, 0, 0]))
    assert not det.ok and "edge" in det.reason
    assert track(r.render([edge_x + 0.001, 0.0, 0.0], [1, 0, 0])).ok  # fully inside: tracked


def test_fuse_reports_loss_and_disagreement():
    cal = RigCalibration.ideal()
    c = (800 - 1) / 2
    ok = Detection(c, c, 100.0)
    assert np.allclose(fuse(ok, ok, cal).position, [0, 0, 0], atol=1e-9)
    lost = Detection(reason="no MR-sized blob")
    f = fuse(ok, lost, cal)
    assert not f.ok and f.position is None and "side" in f.reason
    far = Detection(c + 100, c, 100.0)  # side's x is 100 px (3 mm) away from top's
    assert "disagree" in fuse(ok, far, cal).reason


def test_calibration_from_corner_marks_recovers_a_rotated_camera(tmp_path):
    true = CameraCalibration.ideal("side", fov=0.024)
    th = np.deg2rad(2.0)  # a slightly rotated and offset side camera
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    m = true.matrix.copy()
    m[:, :2] = rot @ m[:, :2]
    m[:, 2] += [3e-4, -2e-4]
    true = CameraCalibration(m, true.axes)
    r = FrameRenderer("side", true, seed=1)
    img = r.render([0.002, 0.0, -0.001], [0, 0, 1])
    assert len(find_marks(img)) == 4  # the MR is not mistaken for a mark
    fit = calibrate_view(img, "side")
    pts = np.array([[0.0, 0.0], [0.009, -0.004], [-0.007, 0.0045]])
    err_px = np.abs(fit.to_pixel(pts) - true.to_pixel(pts)).max()
    assert err_px < 0.2, err_px
    rig = RigCalibration({"top": CameraCalibration.ideal("top"), "side": fit})
    for name in ("cal.json", "cal.yaml"):
        back = RigCalibration.load(rig.save(tmp_path / name))
        assert np.allclose(back.side.matrix, fit.matrix) and back.side.axes == (0, 2)
        assert back.side.residual_px == pytest.approx(fit.residual_px)
    uv = np.array([[12.5, 700.25], [400.0, 3.0]])
    assert np.allclose(fit.to_pixel(fit.to_world(uv)), uv)


@pytest.mark.parametrize("noise_std", [5.0, 8.0])
def test_calibration_finds_the_dim_corner_marks_in_every_noisy_frame(noise_std):
    """The vignetted, gradient-lit corners darken the marks there; at the virtual rig's realistic sensor noise
    (5 grey levels) a threshold on the whole image's median lost one of them in about one frame of ten."""
    cal = RigCalibration.ideal()
    for view, r in rig_renderers(cal, RenderConfig(noise_std=noise_std), seed=0).items():
        for k in range(len(r._bank)):
            fit = calibrate_view(r._bank[k], view)
            assert fit.residual_px < 0.5, (view, k, fit.residual_px)
        img = r.render([0.0085, 0.0, -0.0048], [1, 0, 0])  # the MR on the floor, 1 mm from a corner mark
        assert len(find_marks(img)) == 4


def test_calibration_refuses_bad_input(tmp_path):
    with pytest.raises(ValueError, match="2x3"):
        CameraCalibration(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="singular"):
        CameraCalibration(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="missing"):
        RigCalibration({"top": CameraCalibration.ideal("top")})
    with pytest.raises(FileNotFoundError, match="rig calibrate"):
        RigCalibration.load(tmp_path / "none.json")
    blank = np.full((800, 800), 200, np.uint8)
    with pytest.raises(ValueError, match="found 0 corner marks"):
        calibrate_view(blank, "top")
    with pytest.raises(ValueError, match="min_area"):
        TrackerConfig(min_area=10, max_area=5)
    with pytest.raises(ValueError, match="uint8"):
        track(np.zeros((10, 10), np.float32))
