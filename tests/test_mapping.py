"""Topic -> role detection on common layouts, mapping files, and suggestions."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from tactool.errors import MappingError
from tactool.mapping import Mapping, detect, load_mapping_file, resolve, suggest
from tactool.sources.base import TopicInfo

IMG, CIMG = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
FS, JS = "franka_msgs/msg/FrankaState", "sensor_msgs/msg/JointState"
TW, JOY = "geometry_msgs/msg/Twist", "sensor_msgs/msg/Joy"
LOG = Path("run.bag")


def tops(*pairs: tuple[str, str]) -> list[TopicInfo]:
    return [TopicInfo(name=n, msgtype=t, count=10) for n, t in pairs]


def test_franka_ros_realsense_xense_spacenav() -> None:
    topics = tops(
        ("/camera/color/image_raw", IMG), ("/camera/color/image_raw/compressed", CIMG),
        ("/camera/depth/image_rect_raw", IMG), ("/camera/aligned_depth_to_color/image_raw", IMG),
        ("/wrist_camera/color/image_raw/compressed", CIMG),
        ("/xense_left/image_raw", IMG), ("/xense_left/image_rect", IMG),
        ("/xense_right/image_rect", IMG), ("/xense_right/image_rect/compressed", CIMG),
        ("/franka_state_controller/franka_states", FS), ("/franka_state_controller/joint_states", JS),
        ("/franka_state_controller/joint_states_desired", JS), ("/joint_states", JS),
        ("/franka_gripper/joint_states", JS), ("/spacenav/twist", TW), ("/spacenav/joy", JOY),
        ("/spacenav/offset", "geometry_msgs/msg/Vector3"), ("/turtle1/cmd_vel", TW),
        ("/rosout", "rosgraph_msgs/msg/Log"),
    )
    m = detect(topics, LOG)
    assert m.roles == {
        "third_person": "/camera/color/image_raw",
        "wrist": "/wrist_camera/color/image_raw/compressed",
        "tactile_left": "/xense_left/image_rect",
        "tactile_right": "/xense_right/image_rect",
        "robot_state": "/franka_state_controller/franka_states",
        "joint_states": "/franka_state_controller/joint_states",
        "gripper": "/franka_gripper/joint_states",
        "spacemouse_twist": "/spacenav/twist",
        "spacemouse_joy": "/spacenav/joy",
        "joint_target": "/franka_state_controller/joint_states_desired",  # for --action target
    }
    assert m.origin == "auto" and m.to_dict()["roles"] == m.roles


def test_names_the_synthetic_writer_does_not_use() -> None:
    topics = tops(
        ("/front_cam/image_raw", IMG), ("/eye_in_hand/image_raw/compressed", CIMG),
        ("/digit/left/image", IMG), ("/gelsight_right/image_rect", IMG), ("/gelsight_right/image_raw", IMG),
        ("/franka_robot_state_broadcaster/robot_state", FS),
        ("/franka_robot_state_broadcaster/desired_joint_states", JS),
        ("/joint_states", JS), ("/spacemouse/twist", TW),
    )
    m = detect(topics, LOG)
    assert m.roles == {
        "third_person": "/front_cam/image_raw", "wrist": "/eye_in_hand/image_raw/compressed",
        "tactile_left": "/digit/left/image", "tactile_right": "/gelsight_right/image_rect",
        "robot_state": "/franka_robot_state_broadcaster/robot_state", "joint_states": "/joint_states",
        "spacemouse_twist": "/spacemouse/twist", "joint_target": "/franka_robot_state_broadcaster/desired_joint_states",
    }


@pytest.mark.parametrize(("left", "right"), [
    ("/tactile_l/image", "/tactile_r/image"), ("/xense0/image_rect", "/xense1/image_rect"),
    ("/gripper/finger1/gelslim", "/gripper/finger2/gelslim"), ("/9dtact_left/image", "/9dtact_right/image"),
    ("/tacto/0/image", "/tacto/1/image"),
])
def test_tactile_sides(left: str, right: str) -> None:
    m = detect(tops((right, IMG), (left, IMG), ("/agentview/image", IMG)), LOG)
    assert m.roles == {"tactile_left": left, "tactile_right": right, "third_person": "/agentview/image"}


def test_tactile_beats_camera_words() -> None:
    m = detect(tops(("/wrist/gelsight_left/image_raw", IMG), ("/wrist/image_raw", IMG)), LOG)
    assert m.roles == {"tactile_left": "/wrist/gelsight_left/image_raw", "wrist": "/wrist/image_raw"}


def test_lone_unnamed_camera_is_third_person() -> None:
    assert detect(tops(("/camera/color/image_raw", IMG)), LOG).roles == {"third_person": "/camera/color/image_raw"}
    m = detect(tops(("/camera/color/image_raw", IMG), ("/hand_cam/image", IMG)), LOG)
    assert m.roles == {"third_person": "/camera/color/image_raw", "wrist": "/hand_cam/image"}


def test_folder_streams_named_by_role(tmp_path: Path) -> None:
    (tmp_path / "episode.json").write_text(json.dumps({"task": "wipe"}))
    topics = [TopicInfo(n, t, 3) for n, t in (
        ("third_person", "tactool/ImageFile"), ("wrist", "tactool/ImageFile"), ("tactile_left", "tactool/ImageFile"),
        ("tactile_right", "tactool/ImageFile"), ("robot_state", "tactool/RobotSample"),
        ("spacemouse_twist", "tactool/TwistSample"), ("spacemouse_joy", "tactool/JoySample"))]
    m = detect(topics, tmp_path)
    assert m.roles == {t.name: t.name for t in topics}
    assert m.task == "wipe"


def test_streams_no_name_decides_are_named_after_their_topics() -> None:
    """Every camera and tactile stream is kept: where names do not decide a standard role, each stream gets a
    name of its own from its topic, so none is guessed into a role or dropped."""
    m = detect(tops(("/cam1/image_raw", IMG), ("/cam2/image_raw", IMG), ("/joint_states", JS)), LOG)
    assert m.cameras == {"cam1": "/cam1/image_raw", "cam2": "/cam2/image_raw"}
    assert detect(tops(("/xense/a/image", IMG), ("/xense/b/image", IMG)), LOG).tactile == {
        "a": "/xense/a/image", "b": "/xense/b/image"}
    with pytest.raises(MappingError, match="robot_state"):
        detect(tops(("/arm1/franka_states", FS), ("/arm2/franka_states", FS)), LOG)


def test_three_and_four_cameras_and_three_tactile_sensors() -> None:
    m = detect(tops(("/camera_third/color/image_raw", IMG), ("/camera_wrist/color/image_raw", IMG),
                    ("/camera_side/color/image_raw", IMG), ("/camera_top_down/color/image_raw/compressed", CIMG),
                    ("/camera_side/depth/image_rect_raw", IMG),
                    ("/xense/left/rectify", IMG), ("/xense/right/rectify", IMG), ("/xense/thumb/rectify", IMG)),
               LOG)
    assert m.cameras == {"third_person": "/camera_third/color/image_raw", "wrist": "/camera_wrist/color/image_raw",
                         "side": "/camera_side/color/image_raw",
                         "top_down": "/camera_top_down/color/image_raw/compressed"}
    assert m.tactile == {"left": "/xense/left/rectify", "right": "/xense/right/rectify",
                         "thumb": "/xense/thumb/rectify"}
    assert list(m.images) == ["observation.images.third_person", "observation.images.wrist",
                              "observation.images.side", "observation.images.top_down", "observation.tactile.left",
                              "observation.tactile.right", "observation.tactile.thumb"]
    assert m.roles["tactile_thumb"] == "/xense/thumb/rectify"
    d = m.to_dict()
    assert d["version"] == 2 and Mapping.from_dict(d) == m


def test_bimanual_wrist_cameras_and_a_lone_gelsight() -> None:
    m = detect(tops(("/left_wrist/color/image_raw", IMG), ("/right_wrist/color/image_raw", IMG),
                    ("/camera/color/image_raw", IMG), ("/gelsight_mini/image_raw", IMG)), LOG)
    assert m.cameras == {"third_person": "/camera/color/image_raw", "left_wrist": "/left_wrist/color/image_raw",
                         "right_wrist": "/right_wrist/color/image_raw"}
    assert m.tactile == {"gelsight_mini": "/gelsight_mini/image_raw"}
    assert detect(tops(("/gripper/image_raw", IMG), ("/cam2/image", IMG)), LOG).cameras == {
        "gripper_camera": "/gripper/image_raw", "cam2": "/cam2/image"}  # never a low-dimensional role's name


def test_standard_rig_records_the_version_1_form() -> None:
    m = detect(tops(("/camera_third/color/image_raw", IMG), ("/xense/left/rectify", IMG), ("/joint_states", JS)),
               LOG)
    assert m.to_dict() == {"roles": {"third_person": "/camera_third/color/image_raw",
                                     "tactile_left": "/xense/left/rectify", "joint_states": "/joint_states"},
                           "task": None, "origin": "auto"}
    assert Mapping.from_dict(m.to_dict()) == m


def test_partial_logs_map_what_they_have() -> None:
    assert detect(tops(("/joint_states", JS)), LOG).roles == {"joint_states": "/joint_states"}
    assert detect(tops(("/rosout", "rosgraph_msgs/msg/Log")), LOG).roles == {}
    assert detect([], LOG) == Mapping()


def write(path: Path, data: object) -> Path:
    path.write_text(yaml.safe_dump(data) if path.suffix == ".yaml" else json.dumps(data))
    return path


def test_mapping_file_overrides_and_settles_ties(tmp_path: Path) -> None:
    topics = tops(("/cam1/image_raw", IMG), ("/cam2/image_raw", IMG), ("/joint_states", JS), ("/js2", JS))
    mf = load_mapping_file(write(tmp_path / "rig.yaml", {"version": 1, "task": "peel",
                                                         "roles": {"wrist": "/cam1/image_raw", "joint_states": None}}))
    m = resolve(topics, LOG, mf)
    assert m.roles == {"third_person": "/cam2/image_raw", "wrist": "/cam1/image_raw"}
    assert m.task == "peel" and m.origin == str(tmp_path / "rig.yaml")
    mf = load_mapping_file(write(tmp_path / "rig.json", {"roles": {"third_person": "/cam1/image_rwa"}}))
    with pytest.raises(MappingError, match=r"rig.json: roles.third_person is '/cam1/image_rwa', but run.bag has no "
                                           r"such topic; did you mean '/cam1/image_raw'"):
        resolve(topics, LOG, mf)
    mf = load_mapping_file(write(tmp_path / "wrong.yaml", {"roles": {"wrist": "/joint_states"}}))
    with pytest.raises(MappingError, match="cannot play wrist"):
        resolve(topics, LOG, mf)


def test_mapping_file_validation(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match=r"bad.yaml: .*unknown role 'wirst'; did you mean 'wrist'"):
        load_mapping_file(write(tmp_path / "bad.yaml", {"roles": {"wirst": "/a"}}))
    with pytest.raises(MappingError, match=r"unknown key 'rolse'; did you mean 'roles'"):
        load_mapping_file(write(tmp_path / "bad2.yaml", {"rolse": {}}))
    with pytest.raises(MappingError, match=r"bad3.json: .*version"):
        load_mapping_file(write(tmp_path / "bad3.json", {"version": 3, "roles": {}}))
    with pytest.raises(MappingError, match=r"bad4.yaml: .*'roles' is a required property"):
        load_mapping_file(write(tmp_path / "bad4.yaml", {"task": "x"}))
    with pytest.raises(MappingError, match=r"bad5.yaml: .*roles.wrist"):
        load_mapping_file(write(tmp_path / "bad5.yaml", {"roles": {"wrist": 3}}))
    (tmp_path / "bad6.yaml").write_text("roles: [unclosed")
    with pytest.raises(MappingError, match=r"bad6\.yaml: not valid YAML"):
        load_mapping_file(tmp_path / "bad6.yaml")
    with pytest.raises(MappingError, match=r"missing\.yaml: cannot read"):
        load_mapping_file(tmp_path / "missing.yaml")


def test_suggest_round_trips(tmp_path: Path) -> None:
    topics = tops(("/cam1/image_raw", IMG), ("/cam2/image_raw", IMG), ("/js_a", JS), ("/js_b", JS),
                  ("/rosout", "x/msg/Y"))
    starter = suggest(topics, LOG)
    assert starter["version"] == 2
    assert starter["cameras"] == {"cam1": "/cam1/image_raw", "cam2": "/cam2/image_raw"}
    assert starter["roles"] == {"joint_states": None}
    assert starter["candidates"]["joint_states"] == ["/js_a", "/js_b"]
    assert starter["unmapped"] == ["/js_a", "/js_b", "/rosout"]
    starter["cameras"] = {"third_person": "/cam2/image_raw", "wrist": "/cam1/image_raw"}
    starter["roles"]["joint_states"] = "/js_b"
    m = resolve(topics, LOG, load_mapping_file(write(tmp_path / "starter.yaml", starter)))
    assert m.cameras == {"third_person": "/cam2/image_raw", "wrist": "/cam1/image_raw"}
    assert m.lowdim == {"joint_states": "/js_b"} and m.to_dict()["roles"]["wrist"] == "/cam1/image_raw"


def test_version_2_lists_are_complete_and_checked(tmp_path: Path) -> None:
    topics = tops(("/a/image", IMG), ("/b/image", IMG), ("/gel/image", IMG), ("/joint_states", JS))
    mf = load_mapping_file(write(tmp_path / "v2.yaml", {"version": 2, "cameras": {"front": "/a/image"},
                                                        "tactile": {"pad": "/gel/image"}}))
    m = resolve(topics, LOG, mf)
    assert m.cameras == {"front": "/a/image"} and m.tactile == {"pad": "/gel/image"}  # /b/image: not listed
    assert m.lowdim == {"joint_states": "/joint_states"}
    with pytest.raises(MappingError, match=r"v2b.yaml: cameras.front is '/a/imag', but run.bag has no such topic; "
                                           r"did you mean '/a/image'"):
        resolve(topics, LOG, load_mapping_file(write(tmp_path / "v2b.yaml", {"version": 2,
                                                                             "cameras": {"front": "/a/imag"}})))
    with pytest.raises(MappingError, match=r"v2c.yaml: tactile.pad is '/joint_states' of type .*JointState"):
        resolve(topics, LOG, load_mapping_file(write(tmp_path / "v2c.yaml", {"version": 2,
                                                                             "tactile": {"pad": "/joint_states"}})))
    with pytest.raises(MappingError, match="listed twice"):
        resolve(topics, LOG, load_mapping_file(write(tmp_path / "v2d.yaml", {
            "version": 2, "cameras": {"front": "/a/image"}, "tactile": {"pad": "/a/image"}})))


@pytest.mark.parametrize(("doc", "message"), [
    ({"version": 2, "roles": {"wrist": "/a"}}, r"roles.wrist: version 2 lists image streams under cameras"),
    ({"version": 2, "roles": {"tactile_left": "/a"}}, r"under tactile: \(tactile: \{left: TOPIC\}\)"),
    ({"roles": {}, "cameras": {"a": "/a"}}, r"cameras: only in a version 2 mapping file"),
    ({"version": 2, "cameras": {"Front": "/a"}}, r"cameras.Front: a name is lower case"),
    ({"version": 2, "cameras": {"gripper": "/a"}}, r"cameras.gripper: 'gripper' is taken"),
    ({"version": 2, "camreas": {"a": "/a"}}, r"unknown key 'camreas'; did you mean 'cameras'"),
    ({"version": 2, "roles": {"robot_stat": "/a"}}, r"unknown role 'robot_stat'; did you mean 'robot_state'"),
    ({"version": 3, "roles": {}}, r"version"),
])
def test_version_2_file_errors(tmp_path: Path, doc: dict[str, object], message: str) -> None:
    with pytest.raises(MappingError, match=r"bad.yaml: invalid mapping file: .*" + message):
        load_mapping_file(write(tmp_path / "bad.yaml", doc))


def test_version_1_null_leaves_the_stream_out(tmp_path: Path) -> None:
    topics = tops(("/camera_third/image", IMG), ("/camera_wrist/image", IMG), ("/side_cam/image", IMG))
    mf = load_mapping_file(write(tmp_path / "v1.yaml", {"roles": {"wrist": None}}))
    assert resolve(topics, LOG, mf).cameras == {"third_person": "/camera_third/image", "side": "/side_cam/image"}
