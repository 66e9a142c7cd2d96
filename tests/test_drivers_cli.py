"""`endolock drives scan|check` against the simulators, and its bad-input paths."""

import re

import pytest

from endolock.cli import main

pytestmark = pytest.mark.timeout(20)


@pytest.mark.parametrize("backend,model", [("dynamixel", "model=XM430-W350"), ("cia402", "model=endolock CiA 402 sim drive")])
def test_scan_lists_every_simulated_drive(capsys, backend, model):
    assert main(["drives", "scan", "--backend", backend, "--sim"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["id=1", "id=2", "id=3", "id=4"]
    assert all(model in ln for ln in lines)


@pytest.mark.parametrize("backend", ["dynamixel", "cia402"])
def test_check_moves_one_drive_and_reports(capsys, backend):
    assert main(["drives", "check", "--backend", backend, "--sim", "--id", "3", "--move-rad", "0.2"]) == 0
    out = capsys.readouterr().out
    assert re.match(r"id=3 ok: enabled, moved \+0\.(199|200)\d rad \(asked \+0\.2000\)", out), out


def test_check_of_an_absent_id_fails_with_one_line(capsys):
    assert main(["drives", "check", "--backend", "dynamixel", "--sim", "--id", "9"]) == 1
    err = capsys.readouterr().err
    assert "no reply from servo id 9" in err and err.count("\n") == 1


@pytest.mark.parametrize("argv,match", [
    (["--backend", "dynamixel", "--port", "/dev/ttyNOPE9"], "serial port /dev/ttyNOPE9 does not exist"),
    (["--backend", "cia402", "--interface", "socketcan", "--channel", "nocan9"], "cannot open CAN interface"),
    (["--backend", "dynamixel"], "needs --port"),
    (["--backend", "dynamixel", "--port", "/dev/null", "--baud", "7"], "--baud 7: expected one of"),
    (["--backend", "cia402", "--interface", "nosuchif", "--channel", "x"], "cannot open CAN interface 'nosuchif'"),
])
def test_absent_port_or_interface_and_bad_arguments_exit_2(capsys, argv, match):
    assert main(["drives", "scan", *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1
