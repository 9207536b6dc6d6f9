"""Issue 20 §5: every viser/websockets private the console reads is in console.viser_adapter, checked at
start-up: the installed viser passes; one missing is named and the console refuses to start."""

from __future__ import annotations

import pytest
import viser
from viser import _messages
from viser.infra import WebsockServer

from console import guard, viser_adapter
from console.cli import main as retask
from console.viser_adapter import ViserMismatch


def test_the_installed_viser_has_every_private_the_console_reads():
    assert viser_adapter.missing(urdf=True) == []
    viser_adapter.check(urdf=True)
    assert viser.__version__.startswith(viser_adapter.PINNED_VISER + ".")


def _without_broadcast_buffer(monkeypatch) -> None:
    """A viser whose server no longer keeps a ``_broadcast_buffer`` (a renamed private)."""

    def worker(self, ready_sem):  # assigns nothing
        ready_sem.release()

    monkeypatch.setattr(WebsockServer, "_background_worker", worker)


def test_a_missing_private_is_named(monkeypatch):
    _without_broadcast_buffer(monkeypatch)
    with pytest.raises(ViserMismatch) as e:
        viser_adapter.check()
    msg = str(e.value)
    assert "WebsockServer._broadcast_buffer" in msg and f"viser {viser.__version__}" in msg
    assert "refusing to start" in msg and "_live_connections" not in msg  # only what is missing


def test_a_missing_module_attribute_and_a_urdf_private_are_named(monkeypatch):
    from viser.extras import ViserUrdf

    monkeypatch.delattr(_messages, "ShareUrlDisconnect")
    monkeypatch.setattr(ViserUrdf, "__init__", lambda self, *a, **k: None)
    assert [p.where for p in viser_adapter.missing(urdf=False)] == [
        "viser._messages.ShareUrlRequest, ShareUrlDisconnect"]
    with pytest.raises(ViserMismatch) as e:
        viser_adapter.check(urdf=True)
    assert all(n in str(e.value) for n in ("ShareUrlDisconnect", "ViserUrdf._joint_frames",
                                            "ViserUrdf._joint_map_values"))


def test_the_guarded_server_is_not_built_on_a_mismatched_viser(monkeypatch):
    built = []
    monkeypatch.setattr(viser, "ViserServer", lambda *a, **k: built.append(a))
    _without_broadcast_buffer(monkeypatch)
    with pytest.raises(ViserMismatch, match="_broadcast_buffer"):
        guard.guarded_viser("127.0.0.1", 1, guard.OriginPolicy())
    assert built == []


def test_the_console_command_refuses_to_start_with_the_missing_private_named(monkeypatch, capsys):
    started = []
    import console.startup

    monkeypatch.setattr(console.startup, "main", lambda argv: started.append(argv) or 0)
    _without_broadcast_buffer(monkeypatch)
    assert retask(["console", "--no-token", "--no-urdf"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("retask console: the installed viser") and "WebsockServer._broadcast_buffer" in err
    assert started == []
    monkeypatch.undo()
    monkeypatch.setattr(console.startup, "main", lambda argv: started.append(argv) or 0)
    assert retask(["console", "--no-token", "--no-urdf"]) == 0 and started == [["--no-token", "--no-urdf"]]


def test_a_handle_or_server_without_the_private_read_names_it():
    class Handle:
        pass

    with pytest.raises(ViserMismatch, match=r"Handle\._impl"):
        viser_adapter.gui_uuid(Handle())
    with pytest.raises(ViserMismatch, match=r"_websock_server"):
        viser_adapter.live_connections(Handle())
