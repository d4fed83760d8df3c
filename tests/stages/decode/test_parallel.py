"""Decoding one bag in several processes: the same output as in one, the split, and failing children."""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import pytest

from pipeline.errors import BagError, ConfigError
from pipeline.shards import ShardWriter
from stages.decode.dispatcher import PassResult
from stages.decode.parallel import PROCESSES_ENV, DecodeProcessError, TopicLoad, decode_processes, partition, run_passes
from stages.decode.router import Route
from stages.decode.writers.protocol import StreamReport
from tests.helpers.stage_runs import decode_run


def _digests(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("run", ["mini_run", "mini_faults_run"])  # the faults: skipped messages, quarantines
def test_two_processes_write_what_one_writes(run: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             request: pytest.FixtureRequest) -> None:
    recording = request.getfixturevalue(run)
    monkeypatch.setenv(PROCESSES_ENV, "1")
    one = decode_run(recording, tmp_path / "one")
    monkeypatch.setenv(PROCESSES_ENV, "2")
    two = decode_run(recording, tmp_path / "two")
    assert len(_digests(one)) > 50 and _digests(one) == _digests(two)  # every shard and the manifest, byte for byte
    if run == "mini_faults_run":
        assert json.loads((two / "_manifest.json").read_text())["qa"]["input_damage"]  # warnings to merge


def _load(topic: str, kind: str, stream: str, messages: int) -> TopicLoad:
    return TopicLoad(Route(topic, "t/msg/T", kind, stream, "table"), messages)


def test_partition_keeps_units_together_and_balances() -> None:
    loads = [_load("/ev0", "events", "ev0", 15000), _load("/ev1", "events", "ev1", 15000),
             _load("/lidar", "lidar_packets", "lidar", 9600), _load("/lidar_time", "ouster_time_status", "lidar", 700),
             _load("/cam/video", "video", "cam.video", 1200), _load("/cam/meta", "image_meta", "cam.meta", 1200),
             _load("/imu", "imu", "imu", 6000), _load("/imu_time", "timegroup", "imu", 6000)]
    groups = partition(loads, 2)
    assert sorted(t for g in groups for t in g) == sorted(t.route.topic for t in loads)  # each topic once
    where = {t: i for i, g in enumerate(groups) for t in g}
    assert where["/lidar"] == where["/lidar_time"] and where["/imu"] == where["/imu_time"]  # a stream stays whole
    assert where["/cam/video"] == where["/cam/meta"]  # a video stream with the metadata it joins
    assert where["/ev0"] != where["/ev1"]  # the two costliest units go to different processes
    assert len(partition(loads, 1)) == 1
    assert len(partition(loads[:1], 4)) == 1  # no empty group


def test_process_count_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PROCESSES_ENV, raising=False)
    assert 1 <= decode_processes() <= 2
    monkeypatch.setenv(PROCESSES_ENV, "3")
    assert decode_processes() == 3
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(PROCESSES_ENV, bad)
        with pytest.raises(ConfigError, match=PROCESSES_ENV):
            decode_processes()


def _pass(group: list[str], _number: int) -> PassResult:
    if group == ["/bag_error"]:
        raise BagError("/x.mcap: MCAP chunk at byte 7: CRC mismatch")
    if group == ["/dies"]:
        os._exit(3)
    if group == ["/bug"]:
        raise KeyError("a bug")
    return PassResult(reports={group[0]: StreamReport({"messages": 1})}, topics={group[0]: "t/msg/T"})


def test_results_of_children_are_merged(tmp_path: Path) -> None:
    with ShardWriter(tmp_path / "out", "decode", {}) as shards:
        result = run_passes([["/a"], ["/b"], ["/c"]], _pass, _pass, shards)
    assert sorted(result.reports) == ["/a", "/b", "/c"] and sorted(result.topics) == ["/a", "/b", "/c"]


@pytest.mark.parametrize(("topic", "error", "text"), [
    ("/bag_error", BagError, "CRC mismatch"),  # an OctoError comes back as itself
    ("/dies", DecodeProcessError, "exit code 3"),  # a child that ends without a result
    ("/bug", DecodeProcessError, "KeyError: 'a bug'"),  # anything else, with the child's traceback
])
def test_a_failing_child_fails_the_decode(tmp_path: Path, topic: str, error: type, text: str) -> None:
    with pytest.raises(error, match=text), ShardWriter(tmp_path / "out", "decode", {}) as shards:
        run_passes([["/a"], [topic]], _pass, _pass, shards)
    assert not (tmp_path / "out").exists()  # nothing half-written taken as complete


@pytest.mark.parametrize(("topic", "error", "text"), [
    ("/bag_error", BagError, "CRC mismatch"),
    ("/dies", DecodeProcessError, "exit code 3"),
])
def test_the_error_of_a_child_that_failed_first_wins_over_the_parents(tmp_path: Path, topic: str, error: type,
                                                                     text: str) -> None:
    """The parent's pass fails because its child is gone (as a shared-chunk wait finds it): the child's cause is
    what the decode reports."""
    def parent(group: list[str], _number: int) -> PassResult:
        time.sleep(1.0)  # the child fails meanwhile
        raise BagError("decode process 1 ended while the decode processes shared the bag's decompressed chunks")

    with pytest.raises(error, match=text), ShardWriter(tmp_path / "out", "decode", {}) as shards:
        run_passes([["/a"], [topic]], parent, _pass, shards)
