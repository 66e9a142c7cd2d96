import json

from endolock.cli import main


def test_version_and_help(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert capsys.readouterr().out.startswith("endolock ")
    assert main([]) == 2


def test_demo_writes_the_summary_json(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert main(["demo", "--seconds", "2", "--seed", "3", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    for key in ("frames", "final_lock_error_px", "mean_lock_error_px", "overruns", "stages"):
        assert key in summary
    assert all({"p50_ms", "p99_ms"} <= set(v) for v in summary["stages"].values())
    printed = capsys.readouterr().out
    assert "lock error" in printed and "p99 ms" in printed


def test_bad_usage_is_exit_2_with_one_line(capsys):
    assert main(["demo", "--seconds", "-1"]) == 2
    assert "--seconds" in capsys.readouterr().err
    try:
        main(["demo", "--drives", "telepathy"])
    except SystemExit as exc:
        assert exc.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
