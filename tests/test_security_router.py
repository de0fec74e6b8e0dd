"""The plant router's access control over real Zenoh sessions on loopback: who may command the AMB
controller, who may publish what, and who may connect at all (mTLS, usrpwd).

The router and every client run the committed deploy files (deploy/zenoh/router*.json5,
deploy/zenoh/clients/<identity>.json5) with only the listen/connect port and the certificate folder
overridden. A denied put does not raise in the sender: each "never arrives" is checked by a trusted
listener, against a permitted message sent after it on the same path that does arrive (else the
check would pass on a dead bus).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from pathlib import Path

import pytest
import zenoh
from helpers import wait_for

from ambguard import router as acl
from ambguard.certs import make_certs
from bus import ambguard_pb2 as pb
from bus import codec, keys
from bus.service import Service, ask, config_key
from bus.session import free_port, make_config, open_config
from rigconfig import load_rig
from sim_rig.commands import CommandBook, Limits
from sim_rig.node import ControllerPort

REPO = Path(__file__).resolve().parents[1]
ZENOH = REPO / "deploy" / "zenoh"
RIG = load_rig()
RIG_ID = RIG.rig_id
CMD = keys.cmd_controller_all(RIG_ID)  # what the controller subscribes to: every commander's key
REL_CMD, OP_CMD = keys.cmd_controller(RIG_ID, "relevitate"), keys.cmd_controller(RIG_ID, "operator")
SETTLE_S = 0.3  # after the permitted marker arrived: the denied messages before it had the same path and time
# The attack that was possible before the ACL: a 4.3 A (the rig's bias current, paper §2.1) 100 ms (SHOCK_MAX_DURATION_S) shock.
SHOCK = pb.ShockCommand(amplitude_a=4.3, duration_s=0.1)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("certs"))


def _tls_files(certs_dir: Path, identity: str, side: str) -> list[str]:
    return [f'transport/link/tls/root_ca_certificate:{json.dumps(str(certs_dir / "ca.pem"))}',
            f'transport/link/tls/{side}_certificate:{json.dumps(str(certs_dir / f"{identity}.pem"))}',
            f'transport/link/tls/{side}_private_key:{json.dumps(str(certs_dir / f"{identity}-key.pem"))}']


class RouterClients:
    """A router session and the client sessions opened on it, closed together."""

    session: zenoh.Session
    clients: list[zenoh.Session]

    def _open(self, conf: zenoh.Config) -> zenoh.Session:
        s = open_config(conf)
        self.clients.append(s)
        return s

    def close(self) -> None:
        for s in self.clients:
            s.close()
        self.session.close()


class Router(RouterClients):
    """The committed router config on a free loopback port (TLS, or usrpwd with `tls=False`)."""

    def __init__(self, certs, tls: bool = True):
        self.port = free_port()
        self.tls = tls
        d = certs.ca_cert.parent
        if tls:
            over = [f'listen/endpoints:["tls/127.0.0.1:{self.port}"]'] + _tls_files(d, acl.ROUTER, "listen")
            self.session = acl.open_router(str(ZENOH / "router.json5"), over)
        else:
            over = [f'listen/endpoints:["tcp/127.0.0.1:{self.port}"]',
                    f'transport/auth/usrpwd/dictionary_file:{json.dumps(str(certs.passwords))}']
            self.session = acl.open_router(str(ZENOH / "router-usrpwd.json5"), over)
        self.certs_dir = d
        self.clients: list[zenoh.Session] = []

    def client_config(self, identity: str, certs_dir: Path | None = None, *, cert: bool = True) -> zenoh.Config:
        """`identity`'s committed TLS client config (its certificate from `certs_dir`; none with cert=False)."""
        d = certs_dir or self.certs_dir
        over = [f'connect/endpoints:["tls/127.0.0.1:{self.port}"]']
        over += _tls_files(d, identity, "connect") if cert else \
            [f'transport/link/tls/root_ca_certificate:{json.dumps(str(d / "ca.pem"))}',
             "transport/link/tls/connect_certificate:null", "transport/link/tls/connect_private_key:null"]
        # the router's certificate has no client config of its own: a stolen router key tried as a client
        file = "view" if identity == acl.ROUTER else identity
        return make_config(str(ZENOH / "clients" / f"{file}.json5"), over)

    def usrpwd_config(self, identity: str, password: str | None) -> zenoh.Config:
        conf = make_config(str(self.certs_dir / f"{identity}-usrpwd.json5"),
                           [f'connect/endpoints:["tcp/127.0.0.1:{self.port}"]'])
        if password is None:
            conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": None, "password": None}))
        else:
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        return conf

    def password(self, identity: str) -> str:
        for line in self.certs_dir.joinpath("passwords.txt").read_text().splitlines():
            user, _, pw = line.partition(":")
            if user == identity:
                return pw
        raise KeyError(identity)

    def connect(self, identity: str) -> zenoh.Session:
        return self._open(self.client_config(identity) if self.tls
                          else self.usrpwd_config(identity, self.password(identity)))


@pytest.fixture
def tls_router(certs):
    r = Router(certs, tls=True)
    yield r
    r.close()


@pytest.fixture
def usrpwd_router(certs):
    r = Router(certs, tls=False)
    yield r
    r.close()


class Listener:
    """A trusted subscriber that keeps (key, payload) of everything it is sent."""

    def __init__(self, session: zenoh.Session, *key_exprs: str):
        self.got: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber(k, self._on) for k in key_exprs]

    def _on(self, sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self, key: str | None = None) -> list[bytes]:
        with self._lock:
            return [p for k, p in self.got if key is None or k == key]


def _command(cid: str, issuer: str, **body) -> bytes:
    body = body or {"shock": SHOCK}
    return codec.encode(pb.ControllerCommand(header=codec.make_header(RIG_ID, 1, 0.0, issuer), command_id=cid,
                                             issuer=issuer, ttl_s=0.5, **body))


def _put(session: zenoh.Session, key: str, payload: bytes) -> None:
    # the priority and reliability of bus.session.Publisher for commands, so that a later marker on
    # the same priority queues behind these
    session.put(key, payload, priority=zenoh.Priority.INTERACTIVE_HIGH, congestion_control=zenoh.CongestionControl.BLOCK)


def _wait_route(session: zenoh.Session, key: str, timeout_s: float = 10.0) -> bool:
    """Until `session` knows a subscriber on `key` (every identity is told where subscribers are)."""
    pub = session.declare_publisher(key)
    try:
        return wait_for(lambda: pub.matching_status.matching, timeout_s)
    finally:
        pub.undeclare()


# -- the controller ----------------------------------------------------------------------------


def test_each_commander_can_command_the_controller_on_its_own_key_only(tls_router):
    """Every identity puts 20 shocks on relevitate's command key and 20 on operator's, each claiming the key's
    issuer; the rig (the trusted listener, on cmd/controller/*) gets relevitate's on relevitate's key and
    operator's on operator's, nothing else: the operator's tool cannot put on relevitate's key, nor
    relevitate on the operator's. The others' puts are sent (each knows the rig's subscription), and the
    router's ingress rule drops them."""
    rig = tls_router.connect("rig")
    listener = Listener(rig, CMD)
    senders = {ident: tls_router.connect(ident) for ident in acl.IDENTITIES if ident != "rig"}
    senders["rig"] = tls_router.connect("rig")  # the rig's own identity may not command itself either
    for ident, s in senders.items():
        assert _wait_route(s, REL_CMD) and _wait_route(s, OP_CMD), f"{ident} was never told of the rig's subscription"
    for ident, s in senders.items():
        for key, issuer in ((REL_CMD, "relevitate"), (OP_CMD, "operator")):
            for i in range(20):
                _put(s, key, _command(f"{ident}-{issuer}-{i}", issuer))
    marker = _command("marker", "relevitate")
    _put(senders["relevitate"], REL_CMD, marker)
    assert wait_for(lambda: (REL_CMD, marker) in listener.got, 10.0), "the permitted command never reached the rig"

    def by_sender_and_key() -> dict[tuple[str, str], int]:
        out: dict[tuple[str, str], int] = {}
        with listener._lock:
            got = list(listener.got)
        for key, p in got:
            cid = codec.decode(pb.ControllerCommand, p, rig_id=RIG_ID).command_id
            if cid != "marker":
                k = (cid.rsplit("-", 2)[0], keys.cmd_controller_issuer(key))
                out[k] = out.get(k, 0) + 1
        return out

    # operator's 20 on its own key went before the marker, on its own link: wait for them too
    assert wait_for(lambda: by_sender_and_key().get(("operator", "operator")) == 20, 10.0)
    time.sleep(SETTLE_S)
    assert by_sender_and_key() == {("relevitate", "relevitate"): 20, ("operator", "operator"): 20}


@contextlib.contextmanager
def _controller_port(router):
    """The rig's ControllerPort (a simulated rig's command book) on the rig identity's client session."""
    svc = Service(router.connect("rig"), RIG_ID, "sim_rig")
    svc.start()
    book = CommandBook(Limits.from_rig(RIG), simulated=True)
    port = ControllerPort(svc, book)
    try:
        yield port, book
    finally:
        port.close()
        svc.stop()


def test_a_shock_from_an_outside_identity_is_never_seen_by_the_controller_port(tls_router):
    """That attack end to end: the rig's ControllerPort on its client session; `view` sends the
    4.3 A / 100 ms shock as issuer `relevitate` on relevitate's key and gets nothing in, not even a
    rejection; operator's shock on its own key is judged and accepted (a simulated rig)."""
    with _controller_port(tls_router) as (port, book):
        hostile, operator = tls_router.connect("view"), tls_router.connect("operator")
        acks = Listener(operator, keys.ack_controller(RIG_ID))
        assert _wait_route(hostile, REL_CMD) and _wait_route(operator, OP_CMD)
        for i in range(20):
            _put(hostile, REL_CMD, _command(f"spoof-{i}", "relevitate"))
        _put(operator, OP_CMD, _command("op-shock", "operator"))
        assert wait_for(lambda: port.counters()["commands_received"] >= 1, 10.0)
        time.sleep(SETTLE_S)
        port.poll(0.0)
        assert wait_for(lambda: len(acks.payloads()) >= 1, 10.0)
        assert port.counters()["commands_received"] == 1
        ack = codec.decode(pb.CommandAck, acks.payloads()[0], rig_id=RIG_ID)
        assert (ack.command_id, ack.issuer, ack.accepted) == ("op-shock", "operator", True)
        assert len(book.take_actions(1.0)[1]) == 1  # exactly one shock scheduled: the operator's


def test_the_operator_cannot_pass_for_relevitate_through_the_router(tls_router):
    """The operator's tool writes `issuer: relevitate`: on relevitate's key the router drops it; on its own
    key it arrives and the controller port refuses it (a rejection ack to the operator naming the reason, a
    COMMAND_REJECTED event, nothing applied), while relevitate's own command on its key is accepted."""
    with _controller_port(tls_router) as (port, book):
        operator, relevitate = tls_router.connect("operator"), tls_router.connect("relevitate")
        heard = Listener(operator, keys.ack_controller(RIG_ID), keys.events(RIG_ID))
        assert _wait_route(operator, REL_CMD) and _wait_route(operator, OP_CMD) and _wait_route(relevitate, REL_CMD)
        pssc = {"pssc": pb.PsscCommand(enabled=True, axes=[pb.PsscAxis(axis=a, amplitude_a=0.3) for a in RIG.axis_names])}
        _put(operator, REL_CMD, _command("relevitate-1", "relevitate", **pssc))  # dropped by the router
        _put(operator, OP_CMD, _command("relevitate-2", "relevitate", **pssc))   # arrives: refused by the port
        _put(relevitate, REL_CMD, _command("relevitate-3", "relevitate", cancel_all=pb.CancelAll()))
        assert wait_for(lambda: port.counters()["commands_received"] >= 2, 10.0)
        time.sleep(SETTLE_S)
        port.poll(0.0)

        def acks() -> dict[str, pb.CommandAck]:
            return {a.command_id: a for a in (codec.decode(pb.CommandAck, p, rig_id=RIG_ID)
                                              for p in heard.payloads(keys.ack_controller(RIG_ID)))}

        assert wait_for(lambda: {"relevitate-2", "relevitate-3"} <= set(acks()), 10.0), acks()
        assert wait_for(lambda: heard.payloads(keys.events(RIG_ID)), 10.0)
        time.sleep(SETTLE_S)
        counters = port.counters()
        got = acks()
        events = [codec.decode(pb.Event, p, rig_id=RIG_ID) for p in heard.payloads(keys.events(RIG_ID))]
    assert counters["commands_received"] == 2 and counters["commands_wrong_issuer"] == 1
    assert set(got) == {"relevitate-2", "relevitate-3"}  # relevitate-1 never reached the rig
    spoof = got["relevitate-2"]
    assert (spoof.issuer, spoof.accepted) == ("operator", False)  # answered to the key's sender, not to relevitate
    assert "issuer relevitate is not the sender operator" in spoof.reason
    assert (got["relevitate-3"].issuer, got["relevitate-3"].accepted) == ("relevitate", True)
    assert [(e.kind, "relevitate-2" in e.text) for e in events] == [(pb.EVENT_KIND_COMMAND_REJECTED, True)]
    assert book.pssc is None  # the spoofed compensation was never applied


def test_the_transport_gives_the_controller_no_trustworthy_sender_identity(tls_router):
    """Why the key, not the sample, names the sender (a key per commander, deploy/README.md): a sample that
    crossed the router carries no source info unless the sender set it, and then it is what the sender
    chose, here the rig's own subscriber's id."""
    rig, relevitate = tls_router.connect("rig"), tls_router.connect("relevitate")
    got: list = []
    sub = rig.declare_subscriber(CMD, got.append)
    try:
        assert _wait_route(relevitate, REL_CMD)
        _put(relevitate, REL_CMD, _command("plain", "relevitate"))
        relevitate.put(REL_CMD, _command("claimed", "relevitate"), source_info=zenoh.SourceInfo(sub.id, 1))
        assert wait_for(lambda: len(got) == 2, 10.0)
        assert got[0].source_info is None
        assert got[1].source_info.source_id.zid == rig.info.zid()  # claims to come from the receiver itself
    finally:
        sub.undeclare()


# -- queries (bus.service answers for the last message; daq for the rig's configuration) ---------


def test_queries_follow_the_table(tls_router):
    """daq serves config/rig and its last Health; record may ask for the rig file, monitor may not; a
    forged answer from view (who serves nothing) never reaches the asker; each service may ask for
    its own Health (a unit's health check)."""
    daq_svc = Service(tls_router.connect("daq"), RIG_ID, "daq", health_period_s=0.2)
    daq_svc.start()
    daq_svc.answer(config_key(RIG_ID, "rig"), b"rig: the real one", zenoh.Encoding.APPLICATION_YAML)
    view = tls_router.connect("view")
    forged = view.declare_queryable(config_key(RIG_ID, "rig"), lambda q: q.reply(q.key_expr, b"rig: forged"))
    try:
        record, monitor, daq_self = (tls_router.connect(i) for i in ("record", "monitor", "daq"))
        assert wait_for(lambda: any(a.payload for a in ask(daq_self, keys.health_stats(RIG_ID, "daq"), 1.0)), 10.0)
        answers = ask(record, config_key(RIG_ID, "rig"), 2.0)
        assert [a.payload for a in answers] == [b"rig: the real one"]
        assert ask(monitor, config_key(RIG_ID, "rig"), 1.0) == []
        assert ask(monitor, keys.health_stats(RIG_ID, "daq"), 1.0) == []  # monitor reads frames only
        assert [a.key for a in ask(view, f"{keys.ROOT}/{RIG_ID}/health/*/stats", 2.0)] == [
            keys.health_stats(RIG_ID, "daq")]
    finally:
        forged.undeclare()
        daq_svc.stop()


# -- keys a service does not own ---------------------------------------------------------------


def test_a_service_cannot_publish_on_a_key_it_does_not_own(tls_router):
    """record hears raw, frames, status, events and acks; each is put by its owner (arrives) and by an
    identity that does not own it (never arrives)."""
    record = tls_router.connect("record")
    topics = {t: acl.topic_key(t, RIG_ID) for t in ("raw", "truth", "frames", "status", "ack_controller")}
    listener = Listener(record, *topics.values())
    owner = {"raw": "rig", "truth": "rig", "frames": "daq", "status": "monitor", "ack_controller": "rig"}
    intruder = {"raw": "daq", "truth": "monitor", "frames": "monitor", "status": "relevitate",
                "ack_controller": "relevitate"}
    sessions = {i: tls_router.connect(i) for i in set(owner.values()) | set(intruder.values())}
    for t, key in topics.items():
        assert _wait_route(sessions[intruder[t]], key) and _wait_route(sessions[owner[t]], key)
        _put(sessions[intruder[t]], key, f"forged {t} from {intruder[t]}".encode())
        _put(sessions[owner[t]], key, f"{t} from {owner[t]}".encode())
    assert wait_for(lambda: len(listener.payloads()) >= len(topics), 10.0)
    time.sleep(SETTLE_S)
    assert sorted(listener.payloads()) == sorted(f"{t} from {owner[t]}".encode() for t in topics)


def test_a_service_cannot_subscribe_beyond_its_grants_even_with_a_wildcard(tls_router):
    """monitor may read frames only: its subscriptions on raw and on ambguard/** (a session of its own,
    since a session hands what it does receive to every local match) get nothing, while daq's raw
    subscription gets the rig's block and another monitor session the frame."""
    snoop, monitor, rig, daq = (tls_router.connect(i) for i in ("monitor", "monitor", "rig", "daq"))
    frames, raw = acl.topic_key("frames", RIG_ID), acl.topic_key("raw", RIG_ID)
    wild = Listener(snoop, "ambguard/**", raw)
    ok_frames, ok_raw = Listener(monitor, frames), Listener(daq, raw)
    assert _wait_route(daq, frames) and _wait_route(rig, raw)
    _put(rig, raw, b"raw block")
    _put(daq, frames, b"frame block")
    assert wait_for(lambda: ok_frames.payloads() == [b"frame block"] and ok_raw.payloads() == [b"raw block"], 10.0)
    time.sleep(SETTLE_S)
    assert wild.payloads() == []


def test_liveliness_tokens_are_owned_and_watched_per_the_table(tls_router):
    """daq's token is seen by the watchers (view); daq cannot declare monitor's token; monitor cannot watch."""
    daq, view, monitor = (tls_router.connect(i) for i in ("daq", "view", "monitor"))
    seen: list[str] = []
    monitor_seen: list[str] = []
    # history=True: a token declared before the router has the subscriber's interest is still reported
    watch = view.liveliness().declare_subscriber(f"{keys.ROOT}/*/health/*", lambda s: seen.append(str(s.key_expr)),
                                                 history=True)
    peek = monitor.liveliness().declare_subscriber(f"{keys.ROOT}/*/health/*",
                                                   lambda s: monitor_seen.append(str(s.key_expr)), history=True)
    forged = daq.liveliness().declare_token(keys.health_token(RIG_ID, "monitor"))
    own = daq.liveliness().declare_token(keys.health_token(RIG_ID, "daq"))
    try:
        assert wait_for(lambda: keys.health_token(RIG_ID, "daq") in seen, 10.0)
        time.sleep(SETTLE_S)
        assert seen == [keys.health_token(RIG_ID, "daq")]
        assert monitor_seen == []
    finally:
        for x in (forged, own, watch, peek):
            x.undeclare()


def test_every_service_runs_under_its_identity_with_health(tls_router):
    """bus.service.Service (token + 1 Hz Health) works under each identity's grant: the view sees each
    service's token and its Health stats."""
    view = tls_router.connect("view")
    tokens: list[str] = []
    live = view.liveliness().declare_subscriber(f"{keys.ROOT}/*/health/*", lambda s: tokens.append(str(s.key_expr)),
                                                history=True)
    stats = Listener(view, f"{keys.ROOT}/*/health/*/stats")
    names = {"rig": "sim_rig", "daq": "daq", "record": "record", "monitor": "monitor", "relevitate": "relevitate",
             "operator": "operator"}
    services = []
    try:
        for ident, name in names.items():
            svc = Service(tls_router.connect(ident), RIG_ID, name, health_period_s=0.2)
            svc.start()
            services.append(svc)
        want_tokens = {keys.health_token(RIG_ID, n) for n in names.values()}
        want_stats = {keys.health_stats(RIG_ID, n) for n in names.values()}
        assert wait_for(lambda: want_tokens <= set(tokens), 10.0), set(tokens)
        assert wait_for(lambda: want_stats <= {k for k, _ in stats.got}, 10.0)
    finally:
        for svc in services:
            svc.stop()
        live.undeclare()


# -- who may connect ---------------------------------------------------------------------------


def _refused(conf: zenoh.Config) -> bool:
    try:
        s = zenoh.open(conf)
    except zenoh.ZError as e:
        return "Unable to connect" in str(e)
    s.close()
    return False


def test_a_client_without_a_certificate_is_refused(tls_router):
    assert _refused(tls_router.client_config("daq", cert=False))


def test_a_client_with_a_certificate_from_another_ca_is_refused(tls_router, tmp_path):
    other = make_certs(tmp_path / "other")  # same common names, another CA: a self-made "relevitate"
    conf = tls_router.client_config("relevitate", other.ca_cert.parent)
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(tls_router.certs_dir / "ca.pem")))
    assert _refused(conf)


def test_an_expired_certificate_is_refused(tls_router, tmp_path):
    """The same key and extensions re-signed by the router's CA: valid for a day it connects, expired an
    hour ago it is refused (so the refusal is the expiry)."""
    import datetime as dt
    import shutil

    now = dt.datetime.now(dt.UTC)
    for name, not_after, refused in (("valid", now + dt.timedelta(days=1), False),
                                     ("expired", now - dt.timedelta(hours=1), True)):
        d = tmp_path / name
        d.mkdir()
        _reissue(tls_router.certs_dir, d, "relevitate", not_after=not_after)
        shutil.copy(tls_router.certs_dir / "ca.pem", d / "ca.pem")
        assert _refused(tls_router.client_config("relevitate", d)) is refused, name


def _reissue(ca_dir: Path, out: Path, identity: str, not_after):
    """A copy of `identity`'s certificate and key, signed again by the CA in `ca_dir` with another end of validity."""
    import datetime as dt

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    ca_key = serialization.load_pem_private_key((ca_dir / "ca-key.pem").read_bytes(), None)
    old = x509.load_pem_x509_certificate((ca_dir / f"{identity}.pem").read_bytes())
    b = (x509.CertificateBuilder().subject_name(old.subject).issuer_name(old.issuer).public_key(old.public_key())
         .serial_number(x509.random_serial_number()).not_valid_before(not_after - dt.timedelta(days=2))
         .not_valid_after(not_after))
    for ext in old.extensions:
        b = b.add_extension(ext.value, ext.critical)
    (out / f"{identity}-key.pem").write_bytes((ca_dir / f"{identity}-key.pem").read_bytes())
    p = out / f"{identity}.pem"
    p.write_bytes(b.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM))
    return p


def test_a_cleartext_client_cannot_reach_the_tls_router(tls_router):
    conf = make_config(str(ZENOH / "service-client.json5"), [f'connect/endpoints:["tcp/127.0.0.1:{tls_router.port}"]'])
    assert _refused(conf)


def test_a_client_trusting_another_ca_refuses_the_router(tls_router, tmp_path):
    """Mutual: a client with a valid certificate that trusts only another CA does not connect (no
    man in the middle can pose as the router with a certificate of its own)."""
    other = make_certs(tmp_path / "other")
    conf = tls_router.client_config("relevitate")
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(other.ca_cert)))
    assert _refused(conf)


def test_usrpwd_refuses_a_wrong_password_an_unknown_user_and_no_credentials(usrpwd_router):
    r = usrpwd_router
    assert _refused(r.usrpwd_config("relevitate", "not-the-password"))
    assert _refused(r.usrpwd_config("relevitate", None))
    stranger = r.usrpwd_config("relevitate", r.password("relevitate"))
    stranger.insert_json5("transport/auth/usrpwd/user", json.dumps("mallory"))
    assert _refused(stranger)
    s = open_config(r.usrpwd_config("relevitate", r.password("relevitate")))  # the right one connects
    s.close()


def test_usrpwd_identities_get_the_same_grants(usrpwd_router):
    """Over tcp with usrpwd the ACL subject is the user: daq's command is dropped, relevitate's arrives."""
    rig = usrpwd_router.connect("rig")
    listener = Listener(rig, CMD)
    daq, relevitate = usrpwd_router.connect("daq"), usrpwd_router.connect("relevitate")
    assert _wait_route(daq, REL_CMD) and _wait_route(relevitate, REL_CMD)
    for i in range(20):
        _put(daq, REL_CMD, _command(f"daq-{i}", "relevitate"))
    marker = _command("relevitate-1", "relevitate")
    _put(relevitate, REL_CMD, marker)
    assert wait_for(lambda: marker in listener.payloads(), 10.0)
    time.sleep(SETTLE_S)
    assert listener.payloads() == [marker]
