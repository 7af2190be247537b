"""Robot models: the Panda's own kinematics, and URDF chains read by the real URDF library from files written here."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from tactool.core.kinematics import _DH, FLANGE_D, HAND_D, panda_fk
from tactool.core.robot_model import RobotModelError, from_urdf, known, panda

F64 = npt.NDArray[np.float64]
PANDA7 = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_Z = 0.0584
LIMIT = '<limit lower="-6.3" upper="6.3" effort="10" velocity="2"/>'

# UR5e, standard DH
UR_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
UR_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
UR_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
UR_LINKS = ("base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
            "wrist_3_link", "tool0")
UR_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint")


def _num(x: float) -> str:
    return repr(float(x))  # the shortest text that reads back as the same float64


def _link(name: str, mesh: bool = False) -> str:
    if not mesh:
        return f'<link name="{name}"/>'
    geometry = f'<geometry><mesh filename="package://robot/meshes/{name}.dae"/></geometry>'
    return (f'<link name="{name}"><visual>{geometry}</visual><collision><geometry>'
            f'<mesh filename="meshes/collision/{name}.stl"/></geometry></collision></link>')


def _joint(name: str, kind: str, parent: str, child: str, xyz: Sequence[float] = (0, 0, 0),
           rpy: Sequence[float] = (0, 0, 0), axis: Sequence[float] = (0, 0, 1), extra: str = "") -> str:
    moving = kind in ("revolute", "prismatic")
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{" ".join(map(_num, xyz))}" rpy="{" ".join(map(_num, rpy))}"/>'
            f'<axis xyz="{" ".join(map(_num, axis))}"/>{LIMIT if moving else ""}{extra}</joint>')


def _write(path: Path, name: str, links: Sequence[str], joints: Sequence[str]) -> Path:
    path.write_text(f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join([*links, *joints]) + "\n</robot>\n")
    return path


def _panda_urdf(path: Path, fingers: bool = False, mesh: bool = False) -> Path:
    """The Panda from its modified DH steps (a, d, alpha, theta): each step is Rx(alpha) Tx(a) Rz(theta) Tz(d)
    = T(a, -d sin(alpha), d cos(alpha)) Rx(alpha) Rz(theta), a joint origin and a revolute joint about z."""
    links = [f"panda_link{i}" for i in range(9)] + ["panda_hand", "panda_hand_tcp"]
    joints = [_joint(f"panda_joint{i + 1}", "revolute", links[i], links[i + 1],
                     xyz=(a, -d * np.sin(alpha), d * np.cos(alpha)), rpy=(alpha, 0, 0))
              for i, (a, d, alpha) in enumerate(_DH)]
    joints += [_joint("panda_joint8", "fixed", "panda_link7", "panda_link8", xyz=(0, 0, FLANGE_D)),
               _joint("panda_hand_joint", "fixed", "panda_link8", "panda_hand", rpy=(0, 0, -np.pi / 4)),
               _joint("panda_hand_tcp_joint", "fixed", "panda_hand", "panda_hand_tcp", xyz=(0, 0, HAND_D))]
    if fingers:  # as franka_description: the right finger mimics the left one
        links += ["panda_leftfinger", "panda_rightfinger"]
        joints += [_joint("panda_finger_joint1", "prismatic", "panda_hand", "panda_leftfinger",
                          xyz=(0, 0, FINGER_Z), axis=(0, 1, 0)),
                   _joint("panda_finger_joint2", "prismatic", "panda_hand", "panda_rightfinger",
                          xyz=(0, 0, FINGER_Z), axis=(0, -1, 0), extra='<mimic joint="panda_finger_joint1"/>')]
    return _write(path, "panda", [_link(n, mesh) for n in links], joints)


def ur5e_urdf(path: Path) -> Path:
    """UR5e from standard DH steps Rz(theta) Tz(d) Tx(a) Rx(alpha): joint i turns about z, and step i's fixed
    part T(a, 0, d) Rx(alpha) is the origin of the next joint (of the tool link after the last)."""
    names = [*UR_JOINTS, "tool0_joint"]
    joints = []
    for i, name in enumerate(names):
        xyz: tuple[float, ...] = (0.0, 0.0, 0.0) if i == 0 else (UR_A[i - 1], 0.0, UR_D[i - 1])
        rpy: tuple[float, ...] = (0.0, 0.0, 0.0) if i == 0 else (UR_ALPHA[i - 1], 0.0, 0.0)
        joints.append(_joint(name, "revolute" if i < 6 else "fixed", UR_LINKS[i], UR_LINKS[i + 1], xyz, rpy))
    return _write(path, "ur5e", [_link(n, mesh=True) for n in UR_LINKS], joints)


def ur5e_fk(q: F64) -> F64:
    t = np.eye(4)
    for theta, d, a, alpha in zip(q, UR_D, UR_A, UR_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        t = t @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d],
                          [0, 0, 0, 1]])
    return t


def _mdh(a: float, d: float, alpha: float, theta: float) -> F64:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca], [0, 0, 0, 1]])


def _rot(axis: int, angle: float) -> F64:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(4)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _trans(x: float, y: float, z: float) -> F64:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def _random_q(n: int, m: int = 200, seed: int = 0) -> F64:
    return np.random.default_rng(seed).uniform(-np.pi, np.pi, (m, n))


def test_modified_dh_step_is_a_urdf_joint_origin_and_a_turn_about_z() -> None:
    rng = np.random.default_rng(1)
    for a, d, alpha, theta in rng.uniform(-2, 2, (50, 4)):
        urdf_step = _trans(a, -d * np.sin(alpha), d * np.cos(alpha)) @ _rot(0, alpha) @ _rot(2, theta)
        np.testing.assert_allclose(urdf_step, _mdh(a, d, alpha, theta), atol=1e-15)


def test_panda_urdf_matches_panda_fk(tmp_path: Path) -> None:
    model = from_urdf(_panda_urdf(tmp_path / "panda.urdf", mesh=True))  # meshes referenced, none on disk
    assert model.joint_names == PANDA7
    assert (model.base_link, model.ee_link, model.name) == ("panda_link0", "panda_hand_tcp", "panda")
    q = _random_q(7)
    np.testing.assert_allclose(model.fk(q), np.stack([panda_fk(x) for x in q]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(model.fk_one(q[0]), panda_fk(q[0]), rtol=0, atol=1e-9)
    assert model.fk(np.empty((0, 7))).shape == (0, 4, 4)


def test_builtin_panda_is_panda_fk_bit_for_bit() -> None:
    model = panda()
    assert (model.name, model.joint_names, model.ee_link) == ("panda", PANDA7, "panda_hand_tcp")
    q = _random_q(7, m=50, seed=3)
    assert np.array_equal(model.fk(q), np.stack([panda_fk(x) for x in q]))
    assert np.array_equal(model.fk_one(q[0]), panda_fk(q[0]))


def test_known_robots() -> None:
    for name in ("panda", "franka", "Franka Panda", "franka_panda", "FRANKA-PANDA"):
        model = known(name)
        assert model is not None and model.joint_names == PANDA7
    for name in ("fr3", "franka_fr3", "ur5e", "unknown", ""):
        assert known(name) is None


def test_six_axis_arm_matches_standard_dh(tmp_path: Path) -> None:
    model = from_urdf(ur5e_urdf(tmp_path / "ur5e.urdf"))  # every link's meshes are missing
    assert model.joint_names == UR_JOINTS
    assert (model.base_link, model.ee_link) == ("base_link", "tool0")
    q = _random_q(6, seed=2)
    np.testing.assert_allclose(model.fk(q), np.stack([ur5e_fk(x) for x in q]), rtol=0, atol=1e-9)


def test_base_link_below_the_root(tmp_path: Path) -> None:
    model = from_urdf(_panda_urdf(tmp_path / "panda.urdf"), base_link="panda_link2", ee_link="panda_hand_tcp")
    assert model.joint_names == PANDA7[2:]
    q = _random_q(7, m=50, seed=4)
    q[:, :2] = 0.0
    (a1, d1, alpha1), (a2, d2, alpha2) = _DH[0], _DH[1]
    to_link2 = _mdh(a1, d1, alpha1, 0.0) @ _mdh(a2, d2, alpha2, 0.0)
    expected = np.stack([np.linalg.inv(to_link2) @ panda_fk(x) for x in q])
    np.testing.assert_allclose(model.fk(q[:, 2:]), expected, rtol=0, atol=1e-9)


def test_mimic_joint_follows_its_joint_outside_the_chain(tmp_path: Path) -> None:
    path = _panda_urdf(tmp_path / "panda.urdf", fingers=True)
    model = from_urdf(path, ee_link="panda_rightfinger")
    assert model.joint_names == (*PANDA7, "panda_finger_joint1")  # the right finger's joint mimics the left one
    q = _random_q(7, m=50, seed=5)
    width = np.linspace(0.0, 0.04, len(q))
    got = model.fk(np.column_stack([q, width]))
    hand = _rot(2, -np.pi / 4)
    expected = np.stack([panda_fk(x, hand=False) @ hand @ _trans(0, -w, FINGER_Z)
                         for x, w in zip(q, width, strict=True)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(from_urdf(path, ee_link="panda_hand_tcp").fk(q), np.stack([panda_fk(x) for x in q]),
                               rtol=0, atol=1e-9)


def test_joint_index_maps_the_log_order(tmp_path: Path) -> None:
    model = from_urdf(ur5e_urdf(tmp_path / "ur5e.urdf"))
    log_names = ["finger_joint", *reversed(UR_JOINTS), "finger_joint_2"]
    idx = model.joint_index(log_names)
    assert idx == [6, 5, 4, 3, 2, 1]
    q = _random_q(6, m=20, seed=6)
    log_q = np.zeros((len(q), len(log_names)))
    log_q[:, idx] = q
    np.testing.assert_array_equal(model.fk(log_q[:, idx]), model.fk(q))
    assert model.joint_index(list(UR_JOINTS[:5])) is None
    assert panda().joint_index([*PANDA7, "panda_finger_joint1"]) == list(range(7))


def test_joint_count_error_names_the_file_and_the_chain(tmp_path: Path) -> None:
    path = ur5e_urdf(tmp_path / "ur5e.urdf")
    model = from_urdf(path)
    msg = (f"URDF {path}: the chain base_link->tool0 has 6 joints ({', '.join(UR_JOINTS)}), "
           "the log's joint states have 7")
    with pytest.raises(RobotModelError) as e:
        model.check_joints(7)
    assert str(e.value) == msg
    with pytest.raises(RobotModelError, match="the log's joint states have 7"):
        model.fk(np.zeros((3, 7)))
    with pytest.raises(RobotModelError, match=r"fk_one takes one joint vector"):
        model.fk_one(np.zeros((1, 6)))
    with pytest.raises(RobotModelError, match=r"fk takes an \(M, 6\) array"):
        model.fk(np.zeros(6))
    with pytest.raises(RobotModelError, match=r"^Panda: the chain panda_link0->panda_hand_tcp has 7 joints"):
        panda().fk_one(np.zeros(6))
    model.check_joints(6)


def _raises(path: Path, match: str, **kw: str) -> str:
    with pytest.raises(RobotModelError, match=match) as e:
        from_urdf(path, **kw)
    assert str(path) in str(e.value)
    return str(e.value)


def test_file_errors(tmp_path: Path) -> None:
    _raises(tmp_path / "absent.urdf", "no such file")
    (tmp_path / "folder.urdf").mkdir()
    _raises(tmp_path / "folder.urdf", "not a file")
    (tmp_path / "broken.urdf").write_text('<robot name="r"><link name="a"></robot>')
    _raises(tmp_path / "broken.urdf", r"not valid XML \(mismatched tag: line 1")
    (tmp_path / "empty.urdf").write_text("")
    _raises(tmp_path / "empty.urdf", "not valid XML")
    (tmp_path / "scene.urdf").write_text("<sdf><model/></sdf>")
    _raises(tmp_path / "scene.urdf", "not a URDF: the root element is <sdf>, not <robot>")


def test_invalid_urdf_errors(tmp_path: Path) -> None:
    no_limit = '<joint name="j" type="revolute"><parent link="a"/><child link="b"/></joint>'
    _raises(_write(tmp_path / "limit.urdf", "r", [_link("a"), _link("b")], [no_limit]),
            "not a valid URDF: Require joint limit")
    no_parent = '<joint name="j" type="fixed"><child link="b"/></joint>'
    _raises(_write(tmp_path / "parent.urdf", "r", [_link("a"), _link("b")], [no_parent]), "not a valid URDF")
    _raises(_write(tmp_path / "link.urdf", "r", [_link("a")], [_joint("j", "fixed", "a", "ghost")]),
            "not a valid URDF")
    _raises(_write(tmp_path / "apart.urdf", "r", [_link("a"), _link("b")], []),
            "not a valid URDF: Links are not all connected")
    bad_number = ('<joint name="j" type="fixed"><parent link="a"/><child link="b"/>'
                  '<origin xyz="0 x 0.1"/></joint>')
    _raises(_write(tmp_path / "number.urdf", "r", [_link("a"), _link("b")], [bad_number]),
            "not a valid URDF: a vector attribute .* not a number")


def test_link_errors(tmp_path: Path) -> None:
    path = _panda_urdf(tmp_path / "panda.urdf", fingers=True)
    msg = _raises(path, "no link 'panda_hand_tpc' for ee_link", ee_link="panda_hand_tpc")
    assert "did you mean panda_hand_tcp" in msg
    msg = _raises(path, "no link 'panda_link_0' for base_link", base_link="panda_link_0", ee_link="panda_hand")
    assert "did you mean panda_link0" in msg
    msg = _raises(path, "no link 'zzz' for ee_link", ee_link="zzz")
    assert "its links are panda_link0, panda_link1" in msg
    _raises(path, "base_link 'panda_hand' is not above ee_link 'panda_link3'", base_link="panda_hand",
            ee_link="panda_link3")
    _raises(path, "base_link 'panda_leftfinger' is not above ee_link 'panda_rightfinger'",
            base_link="panda_leftfinger", ee_link="panda_rightfinger")
    _raises(path, "no revolute, continuous or prismatic joint between 'panda_link7' and 'panda_hand_tcp'",
            base_link="panda_link7", ee_link="panda_hand_tcp")
    _raises(path, "no revolute, continuous or prismatic joint between 'panda_hand' and 'panda_hand'",
            base_link="panda_hand", ee_link="panda_hand")
    _raises(path, "no revolute, continuous or prismatic joint below 'panda_hand_tcp'", base_link="panda_hand_tcp")


def test_default_ee_must_be_one_leaf(tmp_path: Path) -> None:
    path = _panda_urdf(tmp_path / "panda.urdf", fingers=True)
    _raises(path, "several end-effector links at the end of 8 moving joints from 'panda_link0': "
                  "panda_leftfinger, panda_rightfinger; choose one with ee_link")
    assert from_urdf(path, ee_link="panda_hand_tcp").joint_names == PANDA7
    assert from_urdf(path, base_link="panda_link7", ee_link="panda_leftfinger").joint_names == ("panda_finger_joint1",)


def test_continuous_prismatic_and_unsupported_joints(tmp_path: Path) -> None:
    links = [_link(n) for n in ("world", "base", "slider", "wheel")]
    joints = [_joint("float", "floating", "world", "base"),
              _joint("rail", "prismatic", "base", "slider", axis=(1, 0, 0)),
              '<joint name="spin" type="continuous"><parent link="slider"/><child link="wheel"/>'
              '<origin xyz="0 0 0.5"/><axis xyz="0 1 0"/></joint>']
    path = _write(tmp_path / "cart.urdf", "cart", links, joints)
    _raises(path, "joint 'float' between 'world' and 'wheel' is floating")
    model = from_urdf(path, base_link="base")
    assert (model.joint_names, model.ee_link) == (("rail", "spin"), "wheel")
    got = model.fk_one([0.3, 0.7])
    np.testing.assert_allclose(got, _trans(0.3, 0, 0.5) @ _rot(1, 0.7), rtol=0, atol=1e-12)
