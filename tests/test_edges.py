"""Issue 19 §4, the smaller edges: token sources, log file modes, connection bounds, located log errors."""

from __future__ import annotations

import os
import stat
import threading

import pytest

from console.app import build_parser, main
from console.wire import MAX_TOKEN_FILE_BYTES, TOKEN_ENV, resolve_token
from sim2d.mcap_log import McapLog


def _args(*argv):
    return build_parser().parse_args(list(argv))


# ---------------------------------------------------------------------------------------------- the token


@pytest.mark.parametrize("value", ["", "   ", "\t \t"])
def test_an_empty_or_blank_token_in_the_environment_is_refused(value):
    with pytest.raises(ValueError, match=rf"\${TOKEN_ENV} is set but (empty|only white space).*--no-token"):
        resolve_token(_args(), {TOKEN_ENV: value})


def test_a_blank_token_flag_is_refused_and_no_token_cannot_hide_a_set_token():
    with pytest.raises(ValueError, match="only white space"):
        resolve_token(_args("--token", "  "), {})
    with pytest.raises(ValueError, match="--no-token asks for open access"):
        resolve_token(_args("--no-token"), {TOKEN_ENV: "tok"})
    assert resolve_token(_args("--no-token"), {}) == (None, [])
    with pytest.raises(SystemExit):
        _args("--no-token", "--token", "x")


def test_console_without_a_token_refuses_to_start_unless_no_token(capsys, monkeypatch):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert main(["--port", "1", "--no-urdf"]) == 2  # refused before anything binds
    err = capsys.readouterr().err
    assert "no operator token" in err and "--no-token" in err
    monkeypatch.setenv(TOKEN_ENV, "")
    assert main(["--port", "1", "--no-urdf"]) == 2
    assert "is set but empty" in capsys.readouterr().err


def _resolve_within(args, timeout=60.0):
    """resolve_token in a thread: a hang (the bug) fails the test instead of blocking the suite."""
    out: dict = {}

    def run():
        try:
            out["value"] = resolve_token(args, {})
        except BaseException as e:  # noqa: BLE001 - handed to the test
            out["error"] = e

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(timeout)
    assert not th.is_alive(), "resolve_token did not return"
    return out


def test_token_file_must_be_a_small_regular_file(tmp_path):
    out = _resolve_within(_args("--token-file", "/dev/zero"))
    assert isinstance(out.get("error"), ValueError) and "not a regular file" in str(out["error"])
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)  # opening it blocking would wait for a writer forever
    out = _resolve_within(_args("--token-file", str(fifo)))
    assert isinstance(out.get("error"), ValueError) and "not a regular file" in str(out["error"])
    out = _resolve_within(_args("--token-file", str(tmp_path)))
    assert isinstance(out.get("error"), ValueError)
    big = tmp_path / "big"
    big.write_text("x" * (MAX_TOKEN_FILE_BYTES + 1))
    out = _resolve_within(_args("--token-file", str(big)))
    assert isinstance(out.get("error"), ValueError) and f"longer than {MAX_TOKEN_FILE_BYTES}" in str(out["error"])
    ok = tmp_path / "tok"
    ok.write_text("  secret-tok \n")
    ok.chmod(0o600)
    assert _resolve_within(_args("--token-file", str(ok)))["value"] == ("secret-tok", [])


# ---------------------------------------------------------------------------------------------- log files


@pytest.mark.parametrize("exclusive", [True, False])
def test_logs_and_their_rotated_parts_are_created_0600(tmp_path, exclusive):
    path = tmp_path / "run.mcap"
    if not exclusive:
        path.write_bytes(b"")
        path.chmod(0o644)  # an older file the log overwrites is narrowed too
    old = os.umask(0o022)
    try:
        log = McapLog(path, max_bytes=2000, exclusive=exclusive, chunk_size=256)
        for i in range(200):
            log.write("/event", i * 0.05, {"name": "e", "value": None, "pad": "x" * 50})
        log.close()
    finally:
        os.umask(old)
    assert len(log.paths) > 1
    for p in log.paths:
        assert stat.S_IMODE(os.stat(p).st_mode) == 0o600, p
