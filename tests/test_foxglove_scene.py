"""One Foxglove scene: flight.mcap, depth.mcap and riskmap.mcap opened together.

Read back with the MCAP readers (mcap + mcap_ros2 / mcap_protobuf decoders): the depth
images carry the camera images' stamps to the nanosecond (the sample log's stamps are
Unix times, where float seconds lose up to ~120 ns), every frame of the union of the
files' transforms has one parent, both outputs document the same local ``map`` origin,
and the layout beside them names topics the files hold.
"""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as PbDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from uavnav.cli.main import cli

TF_TYPES = ("tf2_msgs/msg/TFMessage", "foxglove.FrameTransform", "foxglove.FrameTransforms")


def read_mcap(path):
    """(messages {topic: [(schema name, log_time, decoded)]}, metadata {name: dict})."""
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        r = make_reader(fh, decoder_factories=[Ros2Decoders(), PbDecoders()])
        for schema, ch, msg, dec in r.iter_decoded_messages():
            out.setdefault(ch.topic, []).append((schema.name, msg.log_time, dec))
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return out, meta


def _edges(topics) -> set[tuple[str, str]]:
    """(parent, child) of every transform message, ROS 2 or Foxglove."""
    edges = set()
    for msgs in topics.values():
        for schema, _t, m in msgs:
            if schema not in TF_TYPES:
                continue
            if schema == "tf2_msgs/msg/TFMessage":
                edges |= {(tr.header.frame_id, tr.child_frame_id) for tr in m.transforms}
            elif schema == "foxglove.FrameTransforms":
                edges |= {(tr.parent_frame_id, tr.child_frame_id) for tr in m.transforms}
            else:
                edges.add((m.parent_frame_id, m.child_frame_id))
    return edges


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_sample_outputs_form_one_scene(samples, tmp_path):
    out = tmp_path / "o"
    res = CliRunner().invoke(cli, ["build-riskmap", str(samples / "flight.mcap"), "-o", str(out), "--dem",
                                   str(samples / "dem.tif"), "--geoid-offset", "-32", "--max-frames", "12"])
    assert res.exit_code == 0, res.output
    flight, _ = read_mcap(samples / "flight.mcap")
    depth, dmeta = read_mcap(out / "depth.mcap")
    risk, rmeta = read_mcap(out / "riskmap.mcap")

    cam = [_ns(m.header.stamp) for _s, _t, m in flight["/camera/image_raw"]][:12]
    assert cam[0] > 1.6e18  # Unix-time stamps: float seconds would not keep them
    for topic in ("/depth/image", "/depth/std", "/depth/camera_info", "/depth/camera_pose"):
        got = [_ns(m.header.stamp) for _s, _t, m in depth[topic]]
        assert got == cam, topic  # equal to the nanosecond
        assert [t for _s, t, _m in depth[topic]] == cam  # and the MCAP log times too
    snaps = [m.timestamp.seconds * 10**9 + m.timestamp.nanos for _s, _t, m in risk["/riskmap/voxels"]]
    assert set(snaps) <= set(cam)

    edges = _edges(flight) | _edges(depth) | _edges(risk)
    parents: dict[str, set[str]] = {}
    for p, c in edges:
        parents.setdefault(c, set()).add(p)
    assert all(len(p) == 1 for p in parents.values()), parents
    assert parents == {"camera_optical": {"base_link"}, "base_link": {"map"}, "riskmap": {"map"}}

    # one local map frame, its origin documented in both files, small coordinates in it
    o_depth = json.loads(dmeta["uavnav"]["map_origin"])
    assert json.loads(rmeta["uavnav.map"]["map_origin"]) == o_depth
    assert dmeta["uavnav"]["map_crs"] == rmeta["uavnav.map"]["map_crs"] == "EPSG:32610"
    assert o_depth[0] > 1e5 and o_depth[1] > 1e6  # UTM magnitudes live in the origin only
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _s, _t, m in depth["/depth/camera_pose"]])
    assert np.all(np.abs(pos) < 500)
    # the riskmap frame sits at the grid corner: map origin + offset = (west, south, z_bottom)
    g = rmeta["uavnav.riskmap"]
    (tf,) = [m for _s, _t, m in risk["/riskmap/tf_static"]]
    off = tf.transforms[0].translation
    ny, cell = int(g["ny"]), float(g["cell"])
    np.testing.assert_allclose(np.array([off.x, off.y, off.z]) + o_depth,
                               [float(g["west"]), float(g["north"]) - ny * cell, float(g["z_bottom"])])
    # the camera pose of both files is the same point of the map frame
    rp = risk["/riskmap/camera_pose"][0][2].pose.position
    np.testing.assert_allclose([rp.x + off.x, rp.y + off.y, rp.z + off.z], pos[0], atol=1e-6)

    layout = json.loads((out / "foxglove_layout.json").read_text())
    cfg = layout["configById"]
    assert cfg["Image!camera"]["imageMode"]["imageTopic"] in flight
    assert cfg["Image!depth"]["imageMode"]["imageTopic"] in depth
    assert "/riskmap/voxels" in cfg["3D!uavnav"]["topics"] and "/riskmap/voxels" in risk
    assert {layout["layout"]["first"], *layout["layout"]["second"].values()} >= set(cfg)
