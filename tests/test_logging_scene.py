"""The 3D scene: orientations, workspace/coil/obstacle/path entities, frame chains, camera images."""
from __future__ import annotations

import math

import foxglove
import numpy as np
import pytest
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import SceneEntity, SceneUpdate, Timestamp

from microbot.logging.check import CheckError, check_file
from microbot.logging.contract_env import ContractEnv, synthetic_rollout
from microbot.logging.scene import MR_DIAMETER, MR_LENGTH, quat_z_to
from microbot.recording import RolloutLogger


def rot_z(q) -> np.ndarray:
    """Where the unit quaternion q (x, y, z, w) sends +z."""
    x, y, z, w = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def ring_coils(n=8, r=0.06, radius=0.02):
    """n coils on a ring in the xy-plane, axes pointing at the centre (a display-only test geometry)."""
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        p = np.array([r * math.cos(a), r * math.sin(a), 0.01 * (-1) ** i])
        out.append({"position": tuple(p), "axis": tuple(-p / np.linalg.norm(p)), "radius": radius})
    return out


def entities(rep, topic="/scene/static"):
    return {e.id: e for _, msg in rep.decoded[topic] for e in msg.entities}


def test_quat_z_to_rotates_z_onto_the_axis():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    axes = np.concatenate([axes, [[0, 0, 1], [0, 0, -1], [1, 0, 0]]])
    q = quat_z_to(axes)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0)
    for a, qq in zip(axes, q, strict=True):
        assert rot_z(qq) == pytest.approx(a, abs=1e-9)
    assert quat_z_to([0.0, 0.0, 0.0]) == pytest.approx([0, 0, 0, 1])  # no axis: identity
    assert quat_z_to([0.0, 0.0, 5.0]) == pytest.approx([0, 0, 0, 1])  # non-unit input is normalised


def test_static_scene_coils_obstacles_and_path(tmp_path):
    coils = ring_coils()
    obstacles = [{"type": "sphere", "center": (0.001, 0.002, -0.003), "radius": 0.0005},
                 {"type": "box", "center": (0.0, -0.004, -0.004), "size": (0.002, 0.001, 0.002)},
                 {"type": "cylinder", "center": (0.003, 0.0, -0.002), "axis": (0, 0, 1), "radius": 4e-4,
                  "length": 0.006}]
    path = np.array([[0.0, 0.0, -0.004], [0.002, 0.001, -0.003], [0.004, 0.004, 0.0]])
    td = synthetic_rollout(2, 5)
    with RolloutLogger(tmp_path / "s.mcap", worlds="all", coil_poses=coils, obstacles=obstacles,
                       planned_path=path) as lg:
        lg.log(td)
    rep = check_file(tmp_path / "s.mcap")
    ents = entities(rep)
    for w in (0, 1):
        assert {f"env{w}/workspace", f"env{w}/floor", f"env{w}/mr", f"env{w}/target"} <= set(ents)
        for i, c in enumerate(coils):
            ring = ents[f"env{w}/coil{i}"].lines[0]  # a ring in the coil's plot colour, no label
            pos = ring.pose.position
            assert (pos.x, pos.y, pos.z) == pytest.approx(c["position"])
            o = ring.pose.orientation
            assert rot_z((o.x, o.y, o.z, o.w)) == pytest.approx(np.array(c["axis"]), abs=1e-9)
            radii = [np.hypot(q.x, q.y) for q in ring.points]
            assert radii == pytest.approx([c["radius"]] * len(radii)) and all(q.z == 0 for q in ring.points)
            assert not ents[f"env{w}/coil{i}"].texts
    box = ents["env0/workspace"].cubes[0].size
    assert (box.x, box.y, box.z) == pytest.approx((0.020, 0.020, 0.010))
    floor = ents["env0/floor"].cubes[0]
    assert floor.pose.position.z + floor.size.z / 2 == pytest.approx(-0.005)  # top face = container floor
    mr = ents["env0/mr"]
    assert mr.frame_id == "env0/mr" and mr.frame_locked
    assert sum(c.size.z for c in mr.cylinders) == pytest.approx(MR_LENGTH)
    assert mr.cylinders[0].size.x == pytest.approx(MR_DIAMETER)
    obs = entities(rep, "/scene/obstacles")["env1/obstacles"]
    assert obs.spheres[0].size.x == pytest.approx(0.001)
    assert (obs.cubes[0].size.x, obs.cubes[0].size.y) == pytest.approx((0.002, 0.001))
    assert obs.cylinders[0].size.z == pytest.approx(0.006)
    line = entities(rep, "/scene/path")["env0/path"].lines[0]
    assert [(p.x, p.y, p.z) for p in line.points] == [tuple(p) for p in path]


def test_obstacles_and_path_updates_replace_the_old_ones(tmp_path):
    td = synthetic_rollout(1, 6)
    with RolloutLogger(tmp_path / "u.mcap", start_time_ns=0) as lg:
        lg.log(td[:, :3])
        lg.set_obstacles([{"type": "sphere", "center": (0, 0, 0), "radius": 0.001}])
        lg.set_path([[0, 0, 0], [0.001, 0, 0]])
        lg.log(td[:, 3:])
    rep = check_file(tmp_path / "u.mcap")
    (t_obs, upd), = rep.decoded["/scene/obstacles"]
    assert t_obs == 3 * 50_000_000 and upd.deletions[0].type == 1  # 1 = ALL: the update replaces what was there
    assert len(rep.decoded["/scene/path"]) == 1


@pytest.mark.parametrize("bad, match", [
    ([{"type": "cone", "center": (0, 0, 0)}], "obstacle 0: type must be"),
    ([{"type": "sphere", "center": (0, 0, 0), "radius": -1}], "sphere radius must be > 0"),
    ([{"type": "box", "center": (0, 0), "size": (1, 1, 1)}], "obstacle 0 center must be 3 numbers"),
])
def test_bad_obstacles_are_refused_up_front(tmp_path, bad, match):
    with pytest.raises(ValueError, match=match):
        RolloutLogger(tmp_path / "x.mcap", obstacles=bad)


def test_bad_path_and_coils_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"\(K, 3\) array"):
        RolloutLogger(tmp_path / "p.mcap", planned_path=[[0, 0], [1, 1]])
    coils = ring_coils()
    coils[1] = {"position": (0, 0, 0.05), "axis": (0, 0, 0), "radius": 0.02}
    with pytest.raises(ValueError, match="coil 1"):
        RolloutLogger(tmp_path / "c.mcap", coil_poses=coils)


def test_tiled_worlds(tmp_path):
    td = synthetic_rollout(4, 2)
    with RolloutLogger(tmp_path / "t.mcap", worlds="all", world_spacing_m=0.03, start_time_ns=0) as lg:
        lg.log(td)
    tfs = check_file(tmp_path / "t.mcap").transforms_at()[0]
    offsets = [(tfs[f"env{w}"].translation.x, tfs[f"env{w}"].translation.y) for w in range(4)]
    assert np.allclose(offsets, [(0, 0), (0.03, 0), (0, 0.03), (0.03, 0.03)])  # a 2 x 2 grid
    assert all(tfs[f"env{w}"].parent_frame_id == "world" for w in range(4))


def test_checker_rejects_a_frame_without_transform(tmp_path):
    ctx = foxglove.Context()
    with foxglove.open_mcap(tmp_path / "bad.mcap", context=ctx):
        ch = SceneUpdateChannel("/scene/static", context=ctx)
        ch.log(SceneUpdate(entities=[SceneEntity(timestamp=Timestamp(1, 0), frame_id="nowhere", id="x")]),
               log_time=1_000_000_000)
    with pytest.raises(CheckError, match="frame 'nowhere' has no transform"):
        check_file(tmp_path / "bad.mcap")


def test_camera_frames_as_jpeg(tmp_path):
    cv2 = pytest.importorskip("cv2")
    env = ContractEnv(num_worlds=2, pixels=(24, 32), seed=1)
    td = env.rollout(4)
    with RolloutLogger(tmp_path / "cam.mcap", mode="eval", image_every=2) as lg:
        lg.log(td)
        rgb = np.zeros((8, 8, 3), np.uint8)
        rgb[..., 0] = 255  # pure red, RGB
        lg.log_image("side", rgb, world=1)
    rep = check_file(tmp_path / "cam.mcap")
    for w in (0, 1):
        imgs = rep.decoded[f"/env{w}/camera/top"]
        assert len(imgs) == 2  # steps 0 and 2 of 4
        t, msg = imgs[0]
        assert msg.format == "jpeg" and msg.frame_id == f"env{w}"
        img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == (24, 32)
        want = td[w, 0]["next", "pixels_top"].numpy().astype(int)
        assert np.abs(img.astype(int) - want).mean() < 8  # JPEG is lossy; the spot is where the env drew it
        assert np.unravel_index(img.argmax(), img.shape) == pytest.approx(np.unravel_index(want.argmax(), want.shape),
                                                                         abs=2)
    (_, side), = rep.decoded["/env1/camera/side"]
    bgr = cv2.imdecode(np.frombuffer(side.data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr[..., 2].min() > 200 and bgr[..., 0].max() < 60  # red stayed red
    with RolloutLogger(tmp_path / "cam2.mcap") as lg:
        with pytest.raises(ValueError, match="world 0 is not a logged world"):
            lg.log_image("top", np.zeros((4, 4), np.uint8))  # no step logged yet: no frame to put it in
        lg.log(td[0:1, 0])
        with pytest.raises(ValueError, match="uint8 HxW or HxWx3"):
            lg.log_image("top", np.zeros((4, 4, 2), np.uint8))
