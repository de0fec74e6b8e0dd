"""Keys, registry liveness rules, rate-limited logging, sequence tracking, session arguments."""

import argparse
import json
import logging

import pytest

from bus import ambguard_pb2 as pb
from bus import keys, registry, session
from bus.subscriber import RateLimitedLogger, SequenceTracker


def test_keys_are_namespaced_per_rig():
    assert keys.raw("paper-rig") == "ambguard/paper-rig/raw"
    assert keys.cmd_controller("r1", "relevitate") == "ambguard/r1/cmd/controller/relevitate"
    assert keys.cmd_controller_all("r1") == registry.TOPICS["cmd_controller"].key("r1") == "ambguard/r1/cmd/controller/*"
    assert keys.cmd_controller_issuer(keys.cmd_controller("r1", "operator")) == "operator"
    assert keys.ack_controller("r1") == "ambguard/r1/ack/controller"
    assert keys.health_token("r1", "daq") == "ambguard/r1/health/daq"
    assert keys.health_stats("r1", "daq") == "ambguard/r1/health/daq/stats"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "a*", "$x", "a#", "a?", "a b", "-x", "x" * 65])
def test_bad_rig_ids_are_rejected(bad):
    with pytest.raises(ValueError, match="invalid rig id"):
        keys.raw(bad)


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "$x", "a:b", "-x", "x" * 65])
def test_a_command_key_names_one_valid_issuer(bad):
    # the issuer is the key's last chunk (the controller checks the payload's against it): one chunk, no wildcard
    with pytest.raises(ValueError, match="invalid issuer"):
        keys.cmd_controller("r1", bad)


def test_relevitate_refuses_an_issuer_that_cannot_name_its_command_key():
    from relevitate.settings import Settings
    from rigconfig import load_rig

    assert Settings.from_rig(load_rig()).issuer == "relevitate"
    with pytest.raises(ValueError, match="relevitate settings: issuer: invalid issuer"):
        Settings.from_rig(load_rig(), issuer="relevitate/2")


def test_registry_covers_every_message_type_and_raw_rate():
    from bus.codec import MESSAGE_TYPES
    assert {registry.topic_for(t).msg_type for t in MESSAGE_TYPES} == set(MESSAGE_TYPES)
    assert registry.TOPICS["raw"].rate_hz == 10_000 / 100
    assert registry.TOPICS["raw"].drop_when_congested
    assert not registry.TOPICS["cmd_controller"].drop_when_congested
    assert registry.topic_for(pb.Health).key("r") == "ambguard/r/health/*/stats"


def test_liveness_alive_within_ten_periods_and_freq_ok_at_ninety_percent():
    live = registry.Liveness(rate_hz=100.0, window_s=1.0)
    assert not live.alive(0.0)
    for i in range(100):  # exactly nominal for 1 s
        live.update(i / 100)
    assert live.alive(0.99 + 0.099) and not live.alive(0.99 + 0.101)  # 10 periods = 0.1 s
    assert live.freq_ok(0.995)
    slow = registry.Liveness(rate_hz=100.0, window_s=1.0)
    for i in range(89):  # 89 % of nominal
        slow.update(i / 89)
    assert not slow.freq_ok(1.0)


def test_rate_limited_logger_holds_back_and_reports_suppressed(caplog):
    now = [0.0]
    rl = RateLimitedLogger(logging.getLogger("t.rl"), interval_s=5.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="t.rl"):
        written = [rl.warning("k", "bad %d", i) for i in range(1000)]
        assert sum(written) == 1 and rl.suppressed("k") == 999
        assert rl.warning("other", "other key")  # keys are independent
        now[0] = 5.0
        assert rl.warning("k", "bad again")
    assert len(caplog.records) == 3
    assert "999 similar suppressed" in caplog.records[-1].getMessage()


def test_sequence_tracker_counts_gaps_and_restarts():
    t = SequenceTracker()
    assert [t.update("a", s) for s in (5, 6, 9, 10)] == [0, 0, 2, 0]
    assert t.update("a", 1) == 0 and t.resets["a"] == 1  # producer restarted
    assert t.update("b", 100) == 0 and t.total_gaps == 2


def test_zenoh_args_select_file_and_overrides(tmp_path):
    p = argparse.ArgumentParser()
    session.add_zenoh_args(p)
    cfg = tmp_path / "client.json5"
    cfg.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    args = p.parse_args(["--zenoh-config", str(cfg), "--zenoh-cfg", "scouting/multicast/enabled:false",
                         "--zenoh-cfg", 'connect/endpoints:["tcp/127.0.0.1:7448"]'])
    conf = session.make_config(args.zenoh_config, args.zenoh_cfg)
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_default_config_is_a_loopback_peer_without_multicast():
    conf = session.make_config()
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert all("127.0.0.1" in e for e in json.loads(conf.get_json("listen/endpoints")))


@pytest.mark.parametrize("bad", ["nocolon", "mode:", ":x", "no/such/key:1"])
def test_bad_overrides_are_errors(bad):
    with pytest.raises(ValueError, match="zenoh-cfg|KEY:VALUE"):
        session.make_config(None, [bad])
