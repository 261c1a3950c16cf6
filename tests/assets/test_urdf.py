"""URDF / semantics / meta parsing on the hand-written fixture and on bad input."""

import math
from pathlib import Path

import numpy as np
import pytest

from crayon_jax.assets import urdf

DATA = Path(__file__).parent / "data"


def test_parse_fixture():
    r = urdf.parse_urdf(DATA / "door_drawer.urdf")
    assert r.root == "base"
    assert [ln.name for ln in r.links] == [
        "base",
        "link_body",
        "link_door",
        "link_drawer",
        "link_knob_helper",
        "link_knob",
    ]
    types = {j.name: j.type for j in r.joints}
    assert types == {
        "joint_body": "fixed",
        "joint_door": "revolute",
        "joint_drawer": "prismatic",
        "joint_knob_slide": "prismatic",
        "joint_knob": "continuous",
    }
    door = next(j for j in r.joints if j.name == "joint_door")
    assert door.parent == "link_body" and door.child == "link_door"
    assert door.axis == (0.0, -1.0, 0.0)
    assert door.lower == 0.0 and door.upper == pytest.approx(math.pi / 2)
    assert door.origin.xyz == (-0.4, 0.1, 0.31)
    drawer = next(j for j in r.joints if j.name == "joint_drawer")
    assert drawer.axis == (0.0, 0.0, 1.0)  # "0 0 2" normalised
    knob = next(j for j in r.joints if j.name == "joint_knob")
    assert knob.lower is None and knob.upper is None
    assert [j.name for j in r.movable_joints()] == [
        "joint_door",
        "joint_drawer",
        "joint_knob_slide",
        "joint_knob",
    ]
    assert r.link("link_door").visuals[0].origin.xyz == (0.4, -0.1, -0.31)
    assert r.link("link_knob_helper").visuals == ()


def test_rpy_and_quat():
    # PartNet's base joint: rpy (pi/2, 0, -pi/2) maps link y (up) to world z and link z to -x.
    m = urdf.rpy_to_matrix((math.pi / 2, 0, -math.pi / 2))
    np.testing.assert_allclose(m @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(m @ [0, 0, 1], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(m @ [1, 0, 0], [0, -1, 0], atol=1e-12)
    q = urdf.matrix_to_quat(m)
    np.testing.assert_allclose(q, [0.5, 0.5, -0.5, -0.5], atol=1e-12)
    rng = np.random.default_rng(0)
    for rpy in rng.uniform(-3, 3, (20, 3)):
        m = urdf.rpy_to_matrix(rpy)
        w, x, y, z = urdf.matrix_to_quat(m)
        back = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(back, m, atol=1e-9)


def test_forward_kinematics_fixture():
    r = urdf.parse_urdf(DATA / "door_drawer.urdf")
    poses = urdf.link_world_poses(r, {"joint_drawer": 0.2, "joint_door": math.pi / 2})
    # drawer axis is link z = world -x (the front): opening moves it toward -x.
    np.testing.assert_allclose(poses["link_drawer"][:3, 3], [-0.2, 0, 0], atol=1e-12)
    # door hinge axis: link -y = world -z, at the hinge point.
    hinge = poses["link_door"][:3, :3] @ [0, -1, 0]
    np.testing.assert_allclose(hinge, [0, 0, -1], atol=1e-12)


def test_semantics_and_meta():
    sem = urdf.parse_semantics(DATA / "semantics.txt")
    assert sem["link_door"] == ("hinge", "door")
    assert sem["link_drawer"] == ("slider", "drawer")
    assert urdf.read_category(DATA / "meta.json") == "FixtureCabinet"
    assert urdf.parse_semantics(DATA / "absent.txt") == {}


def _write(tmp_path, text):
    p = tmp_path / "mobility.urdf"
    p.write_text(text)
    return p


def test_malformed_urdf(tmp_path):
    p = _write(tmp_path, "<robot><link name='base'>")
    with pytest.raises(urdf.URDFError, match="malformed XML"):
        urdf.parse_urdf(p)


def test_missing_urdf(tmp_path):
    with pytest.raises(FileNotFoundError, match="URDF not found"):
        urdf.parse_urdf(tmp_path / "nope.urdf")


def test_joint_without_limits(tmp_path):
    text = (DATA / "door_drawer.urdf").read_text()
    text = text.replace('<limit lower="0.0" upper="1.5707963267948966"/>', "")
    with pytest.raises(urdf.URDFError, match="joint 'joint_door'.*without <limit"):
        urdf.parse_urdf(_write(tmp_path, text))


@pytest.mark.parametrize(
    "old,new,msg",
    [
        ('type="revolute"', 'type="planar"', "unsupported joint type"),
        (
            '<parent link="link_body"/>\n    <limit lower="0.0"',
            '<parent link="ghost"/>\n    <limit lower="0.0"',
            "unknown link",
        ),
        ('<axis xyz="0 -1 0"/>', '<axis xyz="0 0 0"/>', "zero-length axis"),
        ('<axis xyz="0 -1 0"/>', '<axis xyz="0 nan 0"/>', "finite numbers"),
        ('upper="1.5707963267948966"', 'upper="-1"', "upper"),
    ],
)
def test_bad_joints(tmp_path, old, new, msg):
    text = (DATA / "door_drawer.urdf").read_text()
    assert old in text
    with pytest.raises(urdf.URDFError, match=msg):
        urdf.parse_urdf(_write(tmp_path, text.replace(old, new, 1)))


def test_two_roots(tmp_path):
    text = (
        (DATA / "door_drawer.urdf")
        .read_text()
        .replace('<link name="base"/>', '<link name="base"/><link name="orphan"/>')
    )
    with pytest.raises(urdf.URDFError, match="one root"):
        urdf.parse_urdf(_write(tmp_path, text))
