"""Key expressions of the bus, namespaced per rig: `ambguard/<rig_id>/<topic>`.

Layout (one rig per prefix so one router can serve several rigs and an ACL can be written per rig):

    ambguard/<rig>/raw                     RawBlock           rig or sim_rig -> daq
    ambguard/<rig>/frames                  FrameBlock         daq -> monitor, dashboards
    ambguard/<rig>/truth                   TruthBlock         sim_rig only
    ambguard/<rig>/status                  MonitorStatus      monitor
    ambguard/<rig>/events                  Event              any service
    ambguard/<rig>/cmd/controller/<issuer> ControllerCommand  a key per commander (relevitate, operator; ACL:
                                                              each identity its own), issuer = the last chunk
    ambguard/<rig>/ack/controller          CommandAck         controller (sim_rig or real adapter)
    ambguard/<rig>/cmd/relevitate          ControllerCommand  operator -> relevitate: its mode (body `mode`)
    ambguard/<rig>/ack/relevitate          CommandAck         relevitate: the mode in force (ACL: only its identity)
    ambguard/<rig>/health/<service>        liveliness token   every service
    ambguard/<rig>/health/<service>/stats  Health             every service, ~1 Hz
"""

from __future__ import annotations

import re

ROOT = "ambguard"

# Letters, digits, '-', '_', '.': no key-expression metacharacters ('/', '*', '$', '#', '?', '@')
# and nothing an ACL or a file name would trip on.
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def validate_name(name: str, what: str = "rig id") -> str:
    """Return `name` if it is a valid single key chunk (rig id or service name), else ValueError."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ValueError(
            f"invalid {what} {name!r}: 1-64 characters of letters, digits, '.', '_', '-', "
            "starting with a letter or digit (no '/', '*', '$', '#', '?')"
        )
    return name


def prefix(rig_id: str) -> str:
    return f"{ROOT}/{validate_name(rig_id)}"


def raw(rig_id: str) -> str:
    return f"{prefix(rig_id)}/raw"


def frames(rig_id: str) -> str:
    return f"{prefix(rig_id)}/frames"


def truth(rig_id: str) -> str:
    return f"{prefix(rig_id)}/truth"


def status(rig_id: str) -> str:
    return f"{prefix(rig_id)}/status"


def events(rig_id: str) -> str:
    return f"{prefix(rig_id)}/events"


def cmd_controller(rig_id: str, issuer: str) -> str:
    """The key `issuer` commands the controller on: `.../cmd/controller/<issuer>` (issuer = the commander's
    role: relevitate, operator). The router's ACL gives each commanding identity its own key only, so the key,
    unlike the `issuer` field of the payload, says who sent the command."""
    return f"{prefix(rig_id)}/cmd/controller/{validate_name(issuer, 'issuer')}"


def cmd_controller_all(rig_id: str) -> str:
    """Selector of every commander's key on a rig: what the controller (and the recorder, the view) subscribe to."""
    return f"{prefix(rig_id)}/cmd/controller/*"


def cmd_controller_issuer(key: str) -> str:
    """The issuer a command key names: its last chunk (`relevitate` for `ambguard/r/cmd/controller/relevitate`)."""
    return str(key).rsplit("/", 1)[-1]


def ack_controller(rig_id: str) -> str:
    return f"{prefix(rig_id)}/ack/controller"


def cmd_relevitate(rig_id: str) -> str:
    """The operator's mode switch of relevitate's supervisor (auto / advise / off)."""
    return f"{prefix(rig_id)}/cmd/relevitate"


def ack_relevitate(rig_id: str) -> str:
    """relevitate's answer to a mode command: accepted or refused, and the mode in force."""
    return f"{prefix(rig_id)}/ack/relevitate"


def health_token(rig_id: str, service: str) -> str:
    """Liveliness token key of a service: present exactly while the service runs."""
    return f"{prefix(rig_id)}/health/{validate_name(service, 'service name')}"


def health_stats(rig_id: str, service: str) -> str:
    """Key of a service's ~1 Hz Health messages."""
    return f"{health_token(rig_id, service)}/stats"


def health_tokens_all(rig_id: str) -> str:
    """Selector matching every service's liveliness token on a rig (not the stats keys)."""
    return f"{prefix(rig_id)}/health/*"


def service_from_token(key: str) -> str:
    """The service name at the end of a liveliness token key."""
    return str(key).rsplit("/", 1)[-1]
