"""Telemetry recording: every cycle of a run lands in the MCAP file and reads back."""

from collections import Counter

from endolock.cli import main
from endolock.telemetry.recorder import read_messages


def test_demo_records_every_cycle_to_mcap(tmp_path):
    path = tmp_path / "run.mcap"
    assert main(["demo", "--seconds", "1", "--record", str(path)]) == 0
    counts = Counter(topic for topic, _, _ in read_messages(path))
    assert counts["/loop/cycle"] == 25  # 1 s at 25 Hz
    assert counts["/drives/setpoints"] == 25 and counts["/truth/target_px"] == 25
    assert 15 <= counts["/vision/target"] <= 25  # one per new frame, after the camera's latency
    cycles = [m for _, _, m in read_messages(path, "/loop/cycle")]
    assert [c["cycle"] for c in cycles] == list(range(25))  # 0-based index of the cycle
    assert "measure" in cycles[-1]["spans_ns"] and cycles[-1]["spans_ns"]["cycle"] > 0
    times = [t for _, t, _ in read_messages(path, "/drives/setpoints")]
    assert times == sorted(times) and times[1] - times[0] == 40_000_000


def test_record_to_an_unwritable_place_is_one_line(tmp_path, capsys):
    assert main(["demo", "--seconds", "1", "--record", str(tmp_path / "no" / "such" / "dir.mcap")]) == 2
    err = capsys.readouterr().err
    assert "cannot write" in err and len(err.strip().splitlines()) == 1
