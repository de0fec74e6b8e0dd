"""A fleet's router (several rigs on one router) over real Zenoh sessions on loopback: the identities that
serve one rig (`rig-01.daq`, `rig-02.rig`, ...) reach that rig's keys only; the fleet-wide ones (the
recorder) reach every rig's.

The router and every client run the files `ambguard router generate --rigs rig-01,rig-02 -o DIR` writes
(DIR/router.json5, DIR/router-usrpwd.json5, DIR/clients/<identity>.json5), with the certificates of
`ambguard certs DIR/certs --rigs rig-01,rig-02` in the folder they name; only the port is overridden.
Each "never arrives" is checked by a trusted listener against a permitted message put after it by the
same sender on the same path, which does arrive (tests/test_security_router.py does the same).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import zenoh
from helpers import wait_for
from test_security_router import SETTLE_S, Listener, RouterClients, _put, _wait_route

from ambguard import router as acl
from ambguard.certs import make_certs
from ambguard.cli import main
from bus import keys
from bus.session import free_port, make_config

RIGS = ("rig-01", "rig-02")


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    """The fleet's generated router and client configs, and its certificates in their certs/; also a
    certificate of the plain `daq` identity (every rig's, on a single-rig router) from the same CA."""
    d = tmp_path_factory.mktemp("fleet-zenoh")
    assert main(["router", "generate", "--rigs", ",".join(RIGS), "-o", str(d)]) == 0
    make_certs(d / "certs", identities=[*acl.fleet_identities(RIGS), "daq"])
    return d


class FleetRouter(RouterClients):
    def __init__(self, d: Path, tls: bool):
        self.d, self.tls, self.port = d, tls, free_port()
        proto = "tls" if tls else "tcp"
        self.session = acl.open_router(str(d / ("router.json5" if tls else "router-usrpwd.json5")),
                                       [f'listen/endpoints:["{proto}/127.0.0.1:{self.port}"]'])
        self.clients: list[zenoh.Session] = []

    def connect(self, identity: str) -> zenoh.Session:
        if self.tls:
            file = self.d / "clients" / f"{identity}.json5"
            over = [f'connect/endpoints:["tls/127.0.0.1:{self.port}"]']
            if not file.exists():  # an identity the fleet's router has no client config for: another's, its own key
                file = self.d / "clients" / "record.json5"
                c = self.d / "certs"
                over += [f'transport/link/tls/connect_certificate:{json.dumps(str(c / f"{identity}.pem"))}',
                         f'transport/link/tls/connect_private_key:{json.dumps(str(c / f"{identity}-key.pem"))}']
        else:
            file = self.d / "certs" / f"{identity}-usrpwd.json5"
            over = [f'connect/endpoints:["tcp/127.0.0.1:{self.port}"]']
        return self._open(make_config(str(file), over))


@pytest.fixture(params=["tls", "usrpwd"])
def fleet_router(fleet_dir, request):
    r = FleetRouter(fleet_dir, tls=request.param == "tls")
    yield r
    r.close()


def _keys(topic: str) -> dict[str, str]:
    return {rig: acl.topic_key(topic, rig) for rig in RIGS}


def test_a_rigs_daq_cannot_put_frames_for_another_rig_and_the_recorder_reads_both(fleet_router):
    """rig-01.daq forges a frame on rig-02's key, then puts its own; rig-02.daq puts its own. The
    fleet-wide recorder, subscribed to both rigs' frames, gets the two own frames only."""
    frames = _keys("frames")
    record = Listener(fleet_router.connect("record"), *frames.values())
    daq1, daq2 = fleet_router.connect("rig-01.daq"), fleet_router.connect("rig-02.daq")
    for s in (daq1, daq2):
        assert all(_wait_route(s, k) for k in frames.values()), "a daq was never told of the recorder's subscriptions"
    for i in range(10):
        _put(daq1, frames["rig-02"], f"forged rig-02 frame {i} from rig-01.daq".encode())
    _put(daq1, frames["rig-01"], b"rig-01 frame")
    _put(daq2, frames["rig-02"], b"rig-02 frame")
    assert wait_for(lambda: len(record.payloads()) >= 2, 10.0), record.got
    time.sleep(SETTLE_S)
    assert sorted(record.got) == [(frames["rig-01"], b"rig-01 frame"), (frames["rig-02"], b"rig-02 frame")]


def test_a_rig_cannot_put_raw_for_another_rig_nor_a_daq_read_another_rigs_raw(fleet_router):
    """rig-02.rig forges raw blocks on rig-01's key, then puts its own; rig-01.rig puts its own. rig-01's daq
    gets rig-01's block only; rig-02's daq subscribes to rig-01's raw too and gets nothing of it; the recorder
    gets both rigs' own blocks."""
    raw = _keys("raw")
    rig1, rig2 = fleet_router.connect("rig-01.rig"), fleet_router.connect("rig-02.rig")
    daq1 = Listener(fleet_router.connect("rig-01.daq"), raw["rig-01"])
    daq2 = Listener(fleet_router.connect("rig-02.daq"), raw["rig-02"], raw["rig-01"])
    record = Listener(fleet_router.connect("record"), *raw.values())
    assert _wait_route(rig1, raw["rig-01"]) and _wait_route(rig2, raw["rig-01"]) and _wait_route(rig2, raw["rig-02"])
    for i in range(10):
        _put(rig2, raw["rig-01"], f"forged rig-01 block {i} from rig-02.rig".encode())
    _put(rig2, raw["rig-02"], b"rig-02 block")
    _put(rig1, raw["rig-01"], b"rig-01 block")
    assert wait_for(lambda: len(record.payloads()) >= 2 and daq1.payloads() and daq2.payloads(), 10.0)
    time.sleep(SETTLE_S)
    assert daq1.got == [(raw["rig-01"], b"rig-01 block")]
    assert daq2.got == [(raw["rig-02"], b"rig-02 block")]
    assert sorted(record.got) == [(raw["rig-01"], b"rig-01 block"), (raw["rig-02"], b"rig-02 block")]


def test_a_rigs_supervisor_commands_its_own_controller_only_and_the_operator_both(fleet_router):
    """rig-01.relevitate's command on rig-02's controller key never arrives, nor its command on rig-01's
    operator key; the operator's tool (fleet-wide) reaches both controllers on its own key, and not on
    relevitate's. Each controller listens on every commander's key of its rig (cmd/controller/*)."""
    cmd = _keys("cmd_controller")
    rel = {rig: keys.cmd_controller(rig, "relevitate") for rig in RIGS}
    op = {rig: keys.cmd_controller(rig, "operator") for rig in RIGS}
    ctl1 = Listener(fleet_router.connect("rig-01.rig"), cmd["rig-01"])
    ctl2 = Listener(fleet_router.connect("rig-02.rig"), cmd["rig-02"])
    sup1, operator = fleet_router.connect("rig-01.relevitate"), fleet_router.connect("operator")
    assert all(_wait_route(s, k) for s in (sup1, operator) for k in (*rel.values(), *op.values()))
    for i in range(10):
        _put(sup1, rel["rig-02"], f"rig-01.relevitate to rig-02 {i}".encode())
        _put(sup1, op["rig-01"], f"rig-01.relevitate as operator {i}".encode())
        _put(operator, rel["rig-01"], f"operator as relevitate {i}".encode())
    _put(sup1, rel["rig-01"], b"rig-01.relevitate to rig-01")
    _put(operator, op["rig-01"], b"operator to rig-01")
    _put(operator, op["rig-02"], b"operator to rig-02")
    assert wait_for(lambda: len(ctl1.payloads()) >= 2 and len(ctl2.payloads()) >= 1, 10.0)
    time.sleep(SETTLE_S)
    assert sorted(ctl1.got) == [(op["rig-01"], b"operator to rig-01"), (rel["rig-01"], b"rig-01.relevitate to rig-01")]
    assert ctl2.got == [(op["rig-02"], b"operator to rig-02")]


def test_the_every_rig_daq_identity_is_nobody_on_a_fleets_router(fleet_dir):
    """A certificate with CN `daq` from the fleet's own CA connects (it verifies), but the fleet's router has
    no policy for it: its frames for rig-01 never arrive, while rig-01.daq's do."""
    r = FleetRouter(fleet_dir, tls=True)
    try:
        frames = acl.topic_key("frames", "rig-01")
        record = Listener(r.connect("record"), frames)
        plain, scoped = r.connect("daq"), r.connect("rig-01.daq")
        assert _wait_route(scoped, frames)
        for i in range(10):
            _put(plain, frames, f"frame {i} from daq".encode())
        _put(scoped, frames, b"frame from rig-01.daq")
        assert wait_for(lambda: record.payloads(), 10.0)
        time.sleep(SETTLE_S)
        assert record.payloads() == [b"frame from rig-01.daq"]
        assert keys.frames("rig-01") == frames
    finally:
        r.close()
