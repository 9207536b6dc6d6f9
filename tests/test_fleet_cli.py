"""``retask fleet --port BASE`` (issue 21 §6: it had no port option): robot i listens on BASE + i and
connects to the others; the printed console command connects to the first."""

from __future__ import annotations

import console.fleet as fleet


class _Proc:
    made: list[list[str]] = []

    def __init__(self, cmd, *a, **kw):
        _Proc.made.append([str(c) for c in cmd])

    def poll(self):
        return 0  # ended at once: launch's wait loop is over

    def wait(self, timeout=None):
        return 0


def test_fleet_port_moves_every_robot_and_the_console_command(monkeypatch, capsys):
    _Proc.made = []
    monkeypatch.setattr(fleet.subprocess, "Popen", _Proc)
    assert fleet.launch(["--scenario", "lab_fleet", "--port", "7600", "--insecure"]) == 0
    cmds = _Proc.made
    assert len(cmds) >= 2
    for i, cmd in enumerate(cmds):
        assert cmd[cmd.index("--listen") + 1] == f"tcp/127.0.0.1:{7600 + i}", cmd
        connects = [cmd[k + 1] for k, a in enumerate(cmd) if a == "--connect"]
        assert connects == [f"tcp/127.0.0.1:{7600 + j}" for j in range(len(cmds)) if j != i], cmd
    assert "retask console --fleet lab_fleet --connect tcp/127.0.0.1:7600 --insecure" in capsys.readouterr().out


def test_fleet_port_out_of_range_is_refused(capsys):
    assert fleet.launch(["--scenario", "lab_fleet", "--port", "0", "--insecure"]) == 2
    assert "--port must be between 1 and" in capsys.readouterr().err
