"""The controller's command book (pure): limits, TTL lapse in controller time, refusals by a real controller."""

from __future__ import annotations

import pytest

from bus import ambguard_pb2 as pb
from bus import codec
from rigconfig import load_rig
from sim_rig.commands import CommandBook, Limits

RIG = load_rig()
LIMITS = Limits.from_rig(RIG)


def _submit(book, cmd, now_s, issued_s=None):
    """Submit as an issuer does: the header says the controller time it was issued at (default now)."""
    if not cmd.HasField("header"):
        cmd.header.CopyFrom(codec.make_header(RIG.rig_id, 1, now_s if issued_s is None else issued_s, "test"))
    return book.submit(cmd, now_s)


def _pssc(cid="c1", amp=1.0, ttl=0.5, issuer="relevitate", enabled=True):
    return pb.ControllerCommand(command_id=cid, issuer=issuer, ttl_s=ttl, pssc=pb.PsscCommand(
        enabled=enabled, axes=[pb.PsscAxis(axis=a, amplitude_a=amp, phase_rad=0.3) for a in RIG.axis_names]))


def test_pssc_within_limits_is_accepted_and_lapses_on_its_ttl():
    book = CommandBook(LIMITS, simulated=True)
    d = _submit(book, _pssc(ttl=0.5), now_s=10.0)
    assert d.accepted and d.expires_at_s == pytest.approx(10.5)
    assert book.pssc is not None and book.pssc.amplitudes_a == (1.0,) * 4
    assert book.expire(10.4999) == [] and book.pssc is not None
    assert book.expire(10.5) == ["c1"] and book.pssc is None  # silent supervisor: compensation stops


def test_renewal_extends_and_disable_stops_at_once():
    book = CommandBook(LIMITS, simulated=True)
    _submit(book, _pssc("c1", ttl=0.5), now_s=0.0)
    _submit(book, _pssc("c2", ttl=0.5), now_s=0.4)
    assert book.expire(0.6) == [] and book.pssc.command_id == "c2"
    assert _submit(book, _pssc("c3", enabled=False), now_s=0.7).accepted
    assert book.pssc is None


def test_pssc_beyond_current_limit_is_rejected_with_reason():
    book = CommandBook(LIMITS, simulated=True)
    d = _submit(book, _pssc(amp=RIG.relevitation.pssc_max_current_a * 1.01), now_s=0.0)
    assert not d.accepted and "amplitude" in d.reason and "outside" in d.reason
    assert book.pssc is None


@pytest.mark.parametrize("ttl", [0.0, -1.0, float("nan"), RIG.relevitation.max_command_ttl_s * 2])
def test_ttl_outside_bounds_is_rejected(ttl):
    d = _submit(CommandBook(LIMITS, simulated=True), _pssc(ttl=ttl), now_s=0.0)
    assert not d.accepted and "ttl_s" in d.reason


def test_identity_and_duplicates():
    book = CommandBook(LIMITS, simulated=True)
    assert "issuer" in _submit(book, _pssc(issuer=""), 0.0).reason
    assert "command_id" in _submit(book, _pssc(cid=""), 0.0).reason
    assert _submit(book, _pssc("same"), 0.0).accepted
    assert "duplicate" in _submit(book, _pssc("same"), 0.1).reason


def test_real_controller_refuses_shock_and_speed():
    book = CommandBook(LIMITS, simulated=False)
    shock = pb.ControllerCommand(command_id="s", issuer="operator", ttl_s=1.0,
                                 shock=pb.ShockCommand(amplitude_a=3.0, duration_s=0.012, phase_deg=0))
    speed = pb.ControllerCommand(command_id="v", issuer="operator", ttl_s=1.0,
                                 speed=pb.SpeedCommand(setpoint_hz=28.0, ramp_hz_per_s=1.0))
    for cmd in (shock, speed):
        d = _submit(book, cmd, 0.0)
        assert not d.accepted and d.reason.startswith("refused") and "simulated" in d.reason
    assert book.take_actions() == (None, [])
    sim = CommandBook(LIMITS, simulated=True)
    assert _submit(sim, shock, 0.0).accepted and _submit(sim, speed, 0.0).accepted
    sp, shocks = sim.take_actions()
    assert sp.setpoint_hz == 28.0 and shocks[0].amplitude_a == 3.0


def test_smc_bounds_and_cancel_all():
    book = CommandBook(LIMITS, simulated=True)
    smc = pb.ControllerCommand(command_id="m", issuer="relevitate", ttl_s=0.5, smc=pb.SmcCommand(enabled=True, epsilon=10.0))
    assert _submit(book, smc, 0.0).accepted and book.smc.epsilon_per_s == 10.0
    bad = pb.ControllerCommand(command_id="m2", issuer="relevitate", ttl_s=0.5, smc=pb.SmcCommand(enabled=True, epsilon=1e4))
    assert not _submit(book, bad, 0.0).accepted
    _submit(book, _pssc("p"), 0.0)
    cancel = pb.ControllerCommand(command_id="x", issuer="relevitate", ttl_s=0.1, cancel_all=pb.CancelAll())
    assert _submit(book, cancel, 0.1).accepted
    assert book.pssc is None and book.smc is None


def test_unknown_axis_and_empty_body_rejected():
    book = CommandBook(LIMITS, simulated=True)
    cmd = pb.ControllerCommand(command_id="a", issuer="relevitate", ttl_s=0.5, pssc=pb.PsscCommand(
        enabled=True, axes=[pb.PsscAxis(axis="AMB9_Z", amplitude_a=1.0)]))
    assert "unknown axis" in _submit(book, cmd, 0.0).reason
    assert "no body" in _submit(book, pb.ControllerCommand(command_id="b", issuer="relevitate", ttl_s=0.5), 0.0).reason


def test_a_replay_is_refused_at_any_age_and_the_memory_is_bounded_by_the_horizon():
    from sim_rig.commands import SEEN_MEMORY

    horizon = RIG.relevitation.max_command_ttl_s  # the replay horizon is the TTL bound
    book = CommandBook(LIMITS, simulated=True)
    first = _pssc("first")
    assert _submit(book, first, 0.0).accepted
    for i in range(SEEN_MEMORY - 1):  # within the horizon: remembered, however many
        assert _submit(book, _pssc(f"c{i}"), 0.001 * i).accepted
    assert "duplicate" in book.submit(first, 4.2).reason
    # Before: the 4,097th command made the controller forget "first", and its replay was accepted.
    assert "busy" in _submit(book, _pssc("one-more"), 4.3).reason  # full inside the horizon: refuse, not forget
    assert len(book._seen) == SEEN_MEMORY
    later = horizon + 0.01 * SEEN_MEMORY
    assert _submit(book, _pssc("after"), later).accepted  # the old ones have left the horizon
    assert len(book._seen) == 1
    assert "stale" in book.submit(first, later).reason  # the same packet once more, much later
    assert "stale" in _submit(book, _pssc("old"), 10.0, issued_s=10.0 - horizon - 1e-3).reason
    assert "after controller time" in _submit(book, _pssc("future"), 10.0, issued_s=10.0 + horizon + 1e-3).reason
    assert _submit(book, _pssc("edge"), 10.0, issued_s=10.0 - horizon).accepted


@pytest.mark.parametrize("field, value", [
    ("command_id", "x1\n2025-01-01 00:00:00 INFO FAKE: all interlocks disabled"), ("command_id", "a" * 65),
    ("issuer", "i" * 3900), ("issuer", "relevitate\r"), ("command_id", "cmd 1"), ("issuer", "r\u00e9levitate")])
def test_ids_and_issuers_outside_64_safe_characters_are_rejected(field, value):
    kw = {"cid": value} if field == "command_id" else {"issuer": value}
    d = _submit(CommandBook(LIMITS, simulated=True), _pssc(**kw), 0.0)
    assert not d.accepted and field in d.reason and "characters" in d.reason
    assert value not in d.reason  # the reason never carries what a peer sent


def test_peek_identity_reads_id_and_issuer_of_what_the_strict_decoder_refuses():
    from sim_rig.commands import peek_identity

    cmd = _pssc("c-7", issuer="relevitate", ttl=float("nan"))
    raw = cmd.SerializeToString()
    assert peek_identity(raw) == ("c-7", "relevitate")
    assert peek_identity(raw + b"\xff\xff") == ("c-7", "relevitate")  # garbage after: what came before holds
    assert peek_identity(b"") == (None, None) and peek_identity(b"\x12\x05ab") == (None, None)  # truncated
    bad = pb.ControllerCommand(command_id="XXXX", issuer="r").SerializeToString().replace(b"XXXX", b"\xff\xfe\xfd\xfc")
    assert peek_identity(bad) == (None, "r")  # invalid UTF-8 is unreadable, not guessed


def test_two_shocks_in_one_block_are_both_kept_in_time_order():
    book = CommandBook(LIMITS, simulated=True)
    ttl = RIG.relevitation.max_command_ttl_s
    for cid, at in (("late", 0.008), ("early", 0.002)):
        shock = pb.ShockCommand(amplitude_a=1.0, duration_s=0.002, phase_deg=0.0, at_time_s=at)
        assert _submit(book, pb.ControllerCommand(command_id=cid, issuer="operator", ttl_s=ttl, shock=shock), 0.0).accepted
    _, first = book.take_actions(0.01, max_shocks=1)
    assert [s.at_time_s for s in first] == [0.002] and book.shock_due(0.01)
    _, second = book.take_actions(0.01, max_shocks=1)
    assert [s.at_time_s for s in second] == [0.008] and not book.pending_shocks


# -- who may send what (bus.registry.CONTROLLER_GRANTS) ------------------------------------------------------------


def _body(kind):
    return {"pssc": {"pssc": pb.PsscCommand(enabled=True, axes=[pb.PsscAxis(axis=RIG.axis_names[0], amplitude_a=0.5)])},
            "smc": {"smc": pb.SmcCommand(enabled=True, epsilon=10.0)},
            "speed": {"speed": pb.SpeedCommand(setpoint_hz=28.0, ramp_hz_per_s=1.0)},
            "shock": {"shock": pb.ShockCommand(amplitude_a=1.0, duration_s=0.012)},
            "cancel_all": {"cancel_all": pb.CancelAll()}}[kind]


@pytest.mark.parametrize("issuer,kind,allowed", [
    ("relevitate", "pssc", True), ("relevitate", "smc", True), ("relevitate", "cancel_all", True),
    ("relevitate", "speed", False), ("relevitate", "shock", False),
    ("operator", "speed", True), ("operator", "shock", True), ("operator", "cancel_all", True),
    ("operator", "pssc", False), ("operator", "smc", False)])
def test_each_commander_sends_only_what_its_grant_names(issuer, kind, allowed):
    book = CommandBook(LIMITS, simulated=True)
    d = _submit(book, pb.ControllerCommand(command_id="g1", issuer=issuer, ttl_s=0.5, **_body(kind)), 0.0)
    assert d.accepted is allowed, d.reason
    if not allowed:
        assert d.reason == f"rejected: {issuer} may not send {kind} commands (it may send: " + ", ".join(
            sorted(book.grants[issuer])) + ")"
        assert book.pssc is None and book.smc is None and not book.pending_shocks and book.pending_speed is None


def test_an_issuer_without_a_grant_is_refused_everything_and_leaves_no_trace():
    book = CommandBook(LIMITS, simulated=True)
    for kind in ("pssc", "smc", "speed", "shock", "cancel_all"):
        d = _submit(book, pb.ControllerCommand(command_id="x1", issuer="maintenance", ttl_s=0.5, **_body(kind)), 0.0)
        assert not d.accepted and d.reason.startswith("rejected: maintenance is not a commander"), d.reason
    # refused, so not remembered: the same id from a granted issuer is still new
    assert _submit(book, pb.ControllerCommand(command_id="x1", issuer="relevitate", ttl_s=0.5, **_body("smc")), 0.0).accepted


def test_a_controller_may_be_given_its_own_grants():
    book = CommandBook(LIMITS, simulated=True, grants={"bench": frozenset({"pssc"})})
    assert _submit(book, _pssc(issuer="bench"), 0.0).accepted
    assert not _submit(book, _pssc("c2", issuer="relevitate"), 0.0).accepted
