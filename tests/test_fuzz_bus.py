"""Bad input on every key the ACL lets a service write, at rate, during a run of every service as its own
process on loopback Zenoh (ambguard.topology.Launch): rig (pace 1) -> daq -> record, monitor, relevitate,
view (--save).

The keys come from the grant table (ambguard.router.GRANTS: each identity's `put` topics, on its own key where a
topic has one per sender, cmd/controller/<role>, and its services' Health), grouped by topic. Hypothesis draws
payloads from a real message of the topic (captured from the bus, or for commands a cancel-all and its ack; for a
topic quiet in this run, one of its type from another):
random bytes, bit flips, truncations, splices, and well-formed messages with a field set to a hostile value
(NaN, huge, empty, long strings, unknown enum values). Each group is put for GROUP_S at the highest rate this
process manages. Afterwards:

- no service died, each still does its job (frames, status, the recorder writing) and stops cleanly;
- every service that subscribes a group's key counted rejections in its Health during that group;
- the recording holds only messages the strict codec accepts, read back with the mcap library.
"""

from __future__ import annotations

import math
import threading
import time

import hypothesis
import pytest
from helpers import chain_topology, wait_for
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ambguard import router as acl
from ambguard.topology import Launch, parse_topology
from bus import ambguard_pb2 as pb
from bus import codec, keys, registry
from daq import recording
from rigconfig import load_rig

RIG = load_rig()
RIG_ID = RIG.rig_id
GROUP_S = 1.0        # fuzzing per key group (8 groups)
BATCH = 40           # payloads per hypothesis example, at most
EXAMPLES = 20        # examples per round
HEALTH_WAIT_S = 5.0  # a service's next Health (1 Hz, bus.registry) on a loaded machine

TOPOLOGY = chain_topology("fuzz", ("record", "view", "monitor", "relevitate"))
# Running identities and the bus service name each runs under; the Health counter each rejects into.
SERVICE_OF = {"rig": "sim_rig", "daq": "daq", "record": "record", "monitor": "monitor", "relevitate": "relevitate",
              "view": "view"}
REJECTED = {"sim_rig": "commands_rejected", "daq": "raw_decode_errors", "record": "decode_errors",
            "monitor": "decode_errors", "relevitate": "decode_errors", "view": "decode_errors"}


def writable_keys() -> dict[str, list[str]]:
    """Key group (registry topic name, or 'health') -> every key of this rig some identity may put on."""
    groups: dict[str, set[str]] = {}
    for ident, g in acl.GRANTS.items():
        for t in g.put:
            groups.setdefault(t, set()).add(acl.topic_key(t, RIG_ID, ident))
        for s in g.services:
            groups.setdefault(acl.HEALTH, set()).add(acl.stats_key(s, RIG_ID))
    return {k: sorted(v) for k, v in groups.items()}


def readers(group: str) -> set[str]:
    """The running services that subscribe the group's keys (from the same table)."""
    return {SERVICE_OF[i] for i, g in acl.GRANTS.items() if i in SERVICE_OF and group in g.subscribe}


def msg_type(group: str):
    return pb.Health if group == acl.HEALTH else registry.TOPICS[group].msg_type


# -- payloads --------------------------------------------------------------------------------------------------

_INT_RANGES = {"int32": (-2**31, 2**31 - 1), "sint32": (-2**31, 2**31 - 1), "sfixed32": (-2**31, 2**31 - 1),
               "int64": (-2**63, 2**63 - 1), "sint64": (-2**63, 2**63 - 1), "sfixed64": (-2**63, 2**63 - 1),
               "uint32": (0, 2**32 - 1), "fixed32": (0, 2**32 - 1), "uint64": (0, 2**64 - 1),
               "fixed64": (0, 2**64 - 1)}
_FLOATS = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 5e-324]),
                    st.floats(allow_nan=True, allow_infinity=True))


def _scalar_fields(msg, out: list) -> list:
    """(message, field) of every scalar field in a message tree, set or not, and of set submessages."""
    for f in msg.DESCRIPTOR.fields:
        if f.message_type is not None:
            if f.is_repeated:
                if f.message_type.GetOptions().map_entry:
                    out.append((msg, f))
                else:
                    for sub in getattr(msg, f.name):
                        _scalar_fields(sub, out)
            elif msg.HasField(f.name):
                _scalar_fields(getattr(msg, f.name), out)
        else:
            out.append((msg, f))
    return out


def _value(draw, f):
    t = f.type
    if t in (f.TYPE_DOUBLE, f.TYPE_FLOAT):
        v = draw(_FLOATS)
        return v if t == f.TYPE_DOUBLE or not math.isfinite(v) or abs(v) < 3e38 else math.copysign(math.inf, v)
    if t == f.TYPE_BOOL:
        return draw(st.booleans())
    if t == f.TYPE_STRING:
        return draw(st.one_of(st.just(""), st.text(max_size=300), st.sampled_from(["../..", "x" * 5000, "a\nb\x00"])))
    if t == f.TYPE_BYTES:
        return draw(st.binary(max_size=9000))
    if t == f.TYPE_ENUM:
        return draw(st.integers(-3, 200))
    name = {f.TYPE_INT32: "int32", f.TYPE_SINT32: "sint32", f.TYPE_SFIXED32: "sfixed32", f.TYPE_INT64: "int64",
            f.TYPE_SINT64: "sint64", f.TYPE_SFIXED64: "sfixed64", f.TYPE_UINT32: "uint32", f.TYPE_FIXED32: "fixed32",
            f.TYPE_UINT64: "uint64", f.TYPE_FIXED64: "fixed64"}[t]
    lo, hi = _INT_RANGES[name]
    return draw(st.one_of(st.sampled_from([lo, hi, 0, 1]), st.integers(lo, hi)))


def _hostile_field(draw, seed: bytes, mt) -> bytes:
    msg = mt.FromString(seed)
    fields = _scalar_fields(msg, [])
    for _ in range(draw(st.integers(1, 3))):
        parent, f = draw(st.sampled_from(fields))
        if f.message_type is not None:  # a map (Health counters): a hostile entry
            getattr(parent, f.name)[draw(st.text(max_size=80))] = draw(st.integers(0, 2**64 - 1))
        elif f.is_repeated:
            rep = getattr(parent, f.name)
            if draw(st.booleans()) and len(rep):
                del rep[draw(st.integers(0, len(rep) - 1))]
            else:
                rep.append(_value(draw, f))
        else:
            setattr(parent, f.name, _value(draw, f))
    return msg.SerializeToString()


class Seed(bytes):
    """A seed payload that shows as its size in hypothesis's reports, not as kilobytes of bytes."""

    def __repr__(self) -> str:
        return f"<{len(self)}-byte seed>"


@st.composite
def payload(draw, seed: bytes, mt) -> bytes:
    kind = draw(st.sampled_from(["bytes", "flip", "cut", "splice", "field", "field"]))
    if kind == "bytes":  # at most 4 kB: noise longer than that finds nothing more, and is slow to draw
        return draw(st.binary(max_size=min(2 * len(seed) + 16, 4096)))
    if kind == "cut":
        return seed[:draw(st.integers(0, max(0, len(seed) - 1)))]
    if kind == "splice":
        i = draw(st.integers(0, len(seed)))
        return seed[:i] + draw(st.binary(min_size=1, max_size=64)) + seed[i + draw(st.integers(0, 8)):]
    if kind == "flip":
        b = bytearray(seed)
        for i, v in draw(st.lists(st.tuples(st.integers(0, len(b) - 1), st.integers(0, 255)), min_size=1,
                                  max_size=8)):
            b[i] = v
        return bytes(b)
    return _hostile_field(draw, seed, mt)


# -- the run ---------------------------------------------------------------------------------------------------


class Watch:
    """On the launcher's session: the latest payload per topic (the seeds), and Health per service with its
    arrival time (monotonic), real or forged: a group's verdict reads a Health that came after the group."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.seeds: dict[str, bytes] = {}
        self.health: dict[str, list[tuple[float, pb.Health]]] = {}
        self.arrivals: dict[str, float] = {}
        self.subs = [session.declare_subscriber(f"{keys.prefix(RIG_ID)}/**", self._on)]
        self.capture = True

    def _on(self, sample) -> None:
        key, now = str(sample.key_expr), time.monotonic()
        data = sample.payload.to_bytes()
        with self.lock:
            self.arrivals[key] = now
        parts = key.split("/")
        if len(parts) == 5 and parts[2] == "health":
            try:
                h = codec.decode(pb.Health, data, rig_id=RIG_ID)
            except codec.DecodeError:
                return
            with self.lock:
                self.health.setdefault(parts[3], []).append((now, h))
                if self.capture:
                    self.seeds[acl.HEALTH] = data
            return
        topic = next((n for n, t in registry.TOPICS.items() if t.key(RIG_ID) == key), None)
        if topic is not None and self.capture:
            try:
                codec.decode(registry.TOPICS[topic].msg_type, data, rig_id=RIG_ID)
            except codec.DecodeError:
                return
            with self.lock:
                self.seeds[topic] = data

    def health_after(self, service: str, t: float) -> pb.Health | None:
        with self.lock:
            return next((h for at, h in self.health.get(service, ()) if at > t and h.service == service), None)

    def health_before(self, service: str, t: float) -> pb.Health | None:
        with self.lock:
            return next((h for at, h in reversed(self.health.get(service, ())) if at < t and h.service == service),
                        None)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _fuzz(session, keys_: list[str], seed: bytes, mt, seconds: float) -> int:
    """Put hypothesis-drawn payloads on `keys_` for `seconds`, in rounds of EXAMPLES examples, round i drawn
    with hypothesis seed i (reproducible round by round); how many were put."""
    sent = [0]

    def round_(i: int):
        @hypothesis.seed(i)
        @settings(max_examples=EXAMPLES, deadline=None, database=None, phases=[Phase.generate],
                  suppress_health_check=list(HealthCheck))
        @given(st.data())
        def blast(data):
            key = data.draw(st.sampled_from(keys_))
            for p in data.draw(st.lists(payload(seed, mt), min_size=1, max_size=BATCH)):
                session.put(key, p)
                sent[0] += 1
        return blast

    deadline = time.monotonic() + seconds
    for i in range(10_000):
        if time.monotonic() >= deadline:
            break
        round_(i)()
    return sent[0]


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz")
    groups = writable_keys()
    verdicts: dict[str, dict] = {}
    with Launch(parse_topology(TOPOLOGY), out=out) as run:
        watch = Watch(run.session)
        try:
            # the seeds: a real message of each topic; a harmless command (cancel all) and the rig's ack of it
            # (the operator's, whose grant has cancel all, so that mutations of it reach the controller's body checks)
            cmd = codec.encode(pb.ControllerCommand(header=codec.make_header(RIG_ID, 1, 0.0, "operator"),
                                                    command_id="fuzz-1", issuer="operator", ttl_s=0.5,
                                                    cancel_all=pb.CancelAll()))
            watch.seeds["cmd_controller"] = cmd

            def seed_of(group: str) -> bytes | None:
                """The group's own message, else one of the same type from another topic (a topic that is quiet
                in this run: relevitate's mode commands and their acks)."""
                with watch.lock:
                    return watch.seeds.get(group) or next(
                        (v for g, v in watch.seeds.items() if g in groups and msg_type(g) is msg_type(group)), None)

            def seeded():
                run.session.put(keys.cmd_controller(RIG_ID, "operator"), cmd)
                return all(seed_of(g) is not None for g in groups)
            assert wait_for(seeded, 90, poll_s=0.5), [g for g in groups if seed_of(g) is None]
            watch.capture = False
            seeds = {g: seed_of(g) for g in groups}
            for group, ks in groups.items():
                mt = msg_type(group)
                t0 = time.monotonic()
                before = {s: watch.health_before(s, t0) for s in readers(group)}
                n = _fuzz(run.session, ks, Seed(seeds[group]), mt, GROUP_S)
                t1 = time.monotonic() + 0.3  # what was put is delivered by then
                time.sleep(0.3)
                after = {}
                for s in readers(group):
                    assert wait_for(lambda s=s, t=t1: watch.health_after(s, t) is not None, HEALTH_WAIT_S), (group, s)
                    after[s] = watch.health_after(s, t1)
                alive = {name: r.proc.poll() is None for name, r in run.services.items()}
                assert all(alive.values()), (group, alive, {k: run.tail(k) for k, v in alive.items() if not v})
                verdicts[group] = {"put": n, "rate_hz": n / GROUP_S, "keys": ks, "before": before, "after": after}
            t_end = time.monotonic()
            # still at work after it all
            assert wait_for(lambda: all(watch.arrivals.get(k, 0) > t_end + 1.0
                                        for k in (keys.frames(RIG_ID), keys.status(RIG_ID), keys.raw(RIG_ID))),
                            HEALTH_WAIT_S * 2), {k: watch.arrivals.get(k, 0) - t_end for k in watch.arrivals}
            alive = {name: r.proc.poll() is None for name, r in run.services.items()}
        finally:
            watch.close()
    yield {"out": out, "run": run, "verdicts": verdicts, "alive": alive, "groups": groups}


def test_every_topic_is_writable_by_someone_and_each_key_group_was_fuzzed(fuzzed):
    assert set(fuzzed["groups"]) == set(registry.TOPICS) | {acl.HEALTH}
    assert set(fuzzed["verdicts"]) == set(fuzzed["groups"])
    for group, v in fuzzed["verdicts"].items():
        assert v["put"] >= 50, (group, v["put"])  # a loaded machine draws slower; each is a rejection to count
    print("\nput per key group (payloads/s):", {g: round(v["rate_hz"]) for g, v in fuzzed["verdicts"].items()})


def test_no_service_died_and_each_stopped_cleanly(fuzzed):
    run = fuzzed["run"]
    assert all(fuzzed["alive"].values()), fuzzed["alive"]
    assert not run.failed, {n: run.tail(n) for n in run.failed}


def test_every_reader_of_a_key_counted_what_it_rejected(fuzzed):
    counted = {}
    for group, v in fuzzed["verdicts"].items():
        assert readers(group), group  # somebody reads every writable key
        for s in readers(group):
            b, a = v["before"].get(s), v["after"][s]
            grew = a.counters.get(REJECTED[s], 0) - (b.counters.get(REJECTED[s], 0) if b is not None else 0)
            counted[(group, s)] = grew
            assert grew > 0, (group, s, REJECTED[s], dict(a.counters))
    print("\nrejections counted (group, service):", counted)


def test_the_recording_holds_only_valid_messages(fuzzed):
    files = sorted(fuzzed["out"].glob("recordings/run-*/*.mcap"))
    assert files and not list(fuzzed["out"].glob("recordings/**/*.active"))
    n = 0
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            assert reader.get_summary() is not None
            for _s, _ch, rec, m in reader.iter_decoded_messages():
                mt = recording.TYPES_BY_SCHEMA[m.DESCRIPTOR.full_name]
                codec.decode(mt, rec.data, rig_id=RIG_ID)  # raises on anything the strict codec refuses
                n += 1
    assert n > 0
