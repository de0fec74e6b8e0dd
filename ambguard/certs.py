"""`ambguard certs DIR`: a test CA, one mTLS certificate and key per bus identity, and the usrpwd dictionary.

What the plant router (deploy/zenoh/router.json5) and each service's client config name:

    DIR/ca.pem                     the CA certificate every link is verified against
    DIR/ca-key.pem                 the CA's key (keep it off the plant hosts once the certificates exist)
    DIR/<identity>.pem, -key.pem   certificate (CN = identity) and key of rig, daq, record, monitor,
                                   relevitate, view, operator, router; for a fleet (--rigs rig-01,rig-02,
                                   or --topology FILE: the identities its services declare) those of
                                   record, view, operator and router, and per rig rig-01.rig,
                                   rig-01.daq, rig-01.monitor, rig-01.relevitate, ... (ambguard.router)
    DIR/passwords.txt              `user:password` lines, the router's usrpwd dictionary (TLS off)
    DIR/<identity>-usrpwd.json5    that identity's client config for the usrpwd router (it holds the password)

The router's identity is the Zenoh router: its certificate carries the names clients dial (subject
alternative names: localhost, 127.0.0.1 and ::1, plus --router-name), since rustls verifies the
server by SAN, never by CN. Every leaf is an end-entity certificate for both client and server
authentication, so any identity's key can also listen (a service that a test runs as a router).
Keys are ECDSA P-256 (rustls's default suite), in PKCS#8 PEM, files 0600. A test CA: one key per
call, no revocation; a plant with its own PKI issues certificates with the same CNs instead.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path

from ambguard.router import (
    DEFAULT_PORT,
    IDENTITIES,
    ROUTER,
    SCOUTING_OFF,
    fleet_identities,
    parse_rigs,
    topology_identities,
    validate_identity,
)

DEFAULT_DAYS = 365
ROUTER_SANS = ("localhost", "127.0.0.1", "::1")
PASSWORD_BYTES = 24  # 192 bits of token_urlsafe: no ':' or whitespace, which the dictionary format would split on


@dataclass(frozen=True)
class Issued:
    """What `make_certs` wrote, by role."""

    ca_cert: Path
    ca_key: Path
    certs: dict[str, tuple[Path, Path]]   # identity -> (certificate, key)
    passwords: Path
    usrpwd_clients: dict[str, Path]        # identity -> client credentials file


def cert_path(directory: str | Path, identity: str) -> Path:
    return Path(directory) / f"{validate_identity(identity)}.pem"


def key_path(directory: str | Path, identity: str) -> Path:
    return Path(directory) / f"{validate_identity(identity)}-key.pem"


def _write(path: Path, data: bytes, private: bool) -> None:
    """Written whole or not at all; private files are created 0600 (never briefly world-readable)."""
    tmp = path.with_name(path.name + ".part")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _san(names) -> list:
    from cryptography import x509

    out = []
    for n in names:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def make_certs(directory: str | Path, *, identities=IDENTITIES, router_names=(), days: int = DEFAULT_DAYS,
               now: dt.datetime | None = None, ca_name: str = "ambguard test CA") -> Issued:
    """Create DIR (if needed) and write a new CA, a certificate per identity and the usrpwd files.
    Existing files of the same names are replaced: the old CA's certificates stop verifying."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not isinstance(days, int) or days < 1:
        raise ValueError(f"certificate validity must be a whole number of days >= 1, got {days!r}")
    identities = [validate_identity(i) for i in identities]
    dup = sorted({i for i in identities if identities.count(i) > 1})
    if dup:
        raise ValueError(f"identity {dup[0]!r} is listed twice")
    for n in router_names:
        if not n or any(c.isspace() for c in n) or "/" in n:
            raise ValueError(f"--router-name must be a host name or an IP address, got {n!r}")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    now = now or dt.datetime.now(dt.UTC)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)  # 5 min: clocks a little apart
    pem = serialization.Encoding.PEM

    def key_bytes(key) -> bytes:
        return key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_name),
                            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ambguard")])
    ca_cert = (x509.CertificateBuilder().subject_name(ca_subject).issuer_name(ca_subject)
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(start).not_valid_after(end)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                            crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
               .sign(ca_key, hashes.SHA256()))
    out_ca, out_ca_key = d / "ca.pem", d / "ca-key.pem"
    _write(out_ca_key, key_bytes(ca_key), private=True)
    _write(out_ca, ca_cert.public_bytes(pem), private=False)

    certs: dict[str, tuple[Path, Path]] = {}
    for ident in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        names = [ident] + (list(ROUTER_SANS) + list(router_names) if ident == ROUTER else [])
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ident),
                                         x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ambguard")]))
                .issuer_name(ca_subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                             data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                             crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.SubjectAlternativeName(_san(names)), critical=False)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        c, k = cert_path(d, ident), key_path(d, ident)
        _write(k, key_bytes(key), private=True)
        _write(c, cert.public_bytes(pem), private=False)
        certs[ident] = (c, k)

    passwords = {ident: secrets.token_urlsafe(PASSWORD_BYTES) for ident in identities}
    out_pw = d / "passwords.txt"
    _write(out_pw, "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode(), private=True)
    clients: dict[str, Path] = {}
    for ident, pw in passwords.items():
        p = d / f"{ident}-usrpwd.json5"
        conf = {"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{DEFAULT_PORT}"]}, "listen": {"endpoints": []},
                "scouting": SCOUTING_OFF, "transport": {"auth": {"usrpwd": {"user": ident, "password": pw}}}}
        text = (f"// The `{ident}` identity as a usrpwd client of the router without TLS (router-usrpwd.json5: the "
                "committed one,\n// or a fleet's from `ambguard router generate --rigs`; tcp, loopback only),\n"
                "// made by `ambguard certs` with its password: keep it 0600.\n" + json.dumps(conf, indent=2) + "\n")
        _write(p, text.encode(), private=True)
        clients[ident] = p
    return Issued(out_ca, out_ca_key, certs, out_pw, clients)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="DIR",
                        help="where to write them (deploy/zenoh/certs is where the committed configs look)")
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS, help=f"validity in days (default {DEFAULT_DAYS})")
    parser.add_argument("--router-name", action="append", default=[], metavar="HOST|IP",
                        help="a further name clients dial the router by (repeatable); localhost, 127.0.0.1 "
                             "and ::1 are always in its certificate")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--rigs", metavar="RIG,RIG", default=None,
                       help="a fleet's rig ids: an identity per rig for rig, daq, monitor and relevitate "
                            "(<rig id>.<role>, e.g. rig-01.daq), and record, view, operator and router for all")
    which.add_argument("--topology", metavar="FILE", default=None,
                       help="the identities a topology's services declare (`identity:`), and the router's")


def run(args: argparse.Namespace) -> int:
    try:
        if args.rigs is not None:
            identities = fleet_identities(parse_rigs(args.rigs))
        elif args.topology is not None:
            identities = topology_identities(args.topology)
        else:
            identities = list(IDENTITIES)
        issued = make_certs(args.directory, identities=identities, router_names=args.router_name, days=args.days)
    except ValueError as e:
        print(f"ambguard certs: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"ambguard certs: cannot write {args.directory}: {e}", file=sys.stderr)
        return 2
    print(f"CA {issued.ca_cert}; certificates for {', '.join(issued.certs)} in {args.directory} "
          f"(valid {args.days} days); usrpwd dictionary {issued.passwords}")
    return 0
