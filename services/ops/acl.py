"""``uavfuse deploy acl``: the router's Zenoh access control, generated from the site config.

Identities are the common names of the mutual-TLS client certificates (never Zenoh ids,
which are not authenticated). For a site with rooftops ``r1 … rn`` they are::

    rooftop-<id>   every agent on that rooftop (camera and radar agents share it)
    fusion         the fusion service
    alerts, ops    read-only operator tools (the alerts CLI; doctor): subscribe and query only
    operator       an operator who may acknowledge alerts (uavfuse alerts ack, the web console)
    interop        the outward bridges (sapient out, cot): read like alerts, own uavfuse/<site>/interop/**
    notify         the notify service (webhooks, MQTT): reads like alerts, owns uavfuse/<site>/notify/**
    simulator      scenario playback: puts raw frame/dwell streams to the agents
    router         the router's own listening certificate (no rights as a client)

What each may do (flows are seen from the router: *ingress* is what a client sends,
*egress* is what the router forwards to it; everything else is denied)::

    rooftop-<id>  put/delete   its own sensors' keys  uavfuse/<site>/<id>/<kind>/<sensor>/**
                  token        its own sensors' liveliness keys
                  queryable    its own sensors' .../status (and receives those queries)
                  subscribe    its own sensors' .../frames (and receives those puts)
    fusion        put/delete, token, queryable   uavfuse/<site>/fusion/**
                  subscribe, liveliness subscribe/query, query   uavfuse/<site>/**
    ops           subscribe, liveliness subscribe/query, query   uavfuse/<site>/**  (nothing else)
    alerts        the same, but subscribe only to uavfuse/<site>/fusion/**
    operator      as alerts, and put   uavfuse/<site>/fusion/ack  (the only identity that may),
                  and subscribe   uavfuse/<site>/*/camera/*/snapshot  (the console's camera crops)
    interop       as alerts, and put/delete, token, queryable   uavfuse/<site>/interop/**
    notify        as alerts, and token, queryable   uavfuse/<site>/notify/**  (no put anywhere)
    simulator     put          every configured sensor's .../frames key

Every publisher (rooftops, fusion, simulator) also receives the site's *subscriber
declarations* (egress ``declare_subscriber`` on ``uavfuse/<site>/**``), and fusion and the
read-only tools the queryable declarations: Zenoh publishers filter on the writer side and
stop sending after the first sample when they never learn of a matching subscriber, and an
egress declaration passes only if its key expression is *included* in the rule's (fusion's
``uavfuse/<site>/*/*/*/detections`` is not inside one rooftop's prefix). This reveals which
key expressions are subscribed, never any data.

The ACL is what ``uavfuse router --acl FILE`` loads (the bare ``access_control`` object);
``--format router`` writes a whole router configuration (JSON5) for a standalone Zenoh router.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from common import exitcodes, keys
from common.config import ConfigError, SiteConfig, load_site

__all__ = [
    "ALERTS_CN",
    "ALERTS_CNS",
    "FUSION_CN",
    "INTEROP_CN",
    "NOTIFY_CN",
    "OPERATOR_CN",
    "OPS_CN",
    "ROUTER_CN",
    "SIMULATOR_CN",
    "build_access_control",
    "build_router_config",
    "identities",
    "rooftop_identity",
]

FUSION_CN = "fusion"
ALERTS_CN = "alerts"
OPS_CN = "ops"
ALERTS_CNS = (ALERTS_CN, OPS_CN)  # the read-only identities
OPERATOR_CN = "operator"  # may acknowledge alerts (put on fusion/ack); reads like alerts
INTEROP_CN = "interop"  # the outward bridges: read like alerts, publish and serve under interop/**
NOTIFY_CN = "notify"  # the notify service: reads like alerts (and queries the history), serves notify/** status
SIMULATOR_CN = "simulator"
ROUTER_CN = "router"

# message groups (Zenoh 1.x access-control message names)
_PUT = ["put", "delete"]
_READ_IN = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"]
_READ_OUT = ["put", "delete", "liveliness_token", "reply"]
_MATCHING = ["declare_subscriber", "declare_queryable"]  # so its publishers/queriers learn of matches


def rooftop_identity(rooftop_id: str) -> str:
    """Certificate common name of a rooftop's agents."""
    return f"rooftop-{rooftop_id}"


def identities(site: SiteConfig) -> list[str]:
    """Every certificate common name a site needs, router first."""
    return [ROUTER_CN, FUSION_CN, *ALERTS_CNS, OPERATOR_CN, INTEROP_CN, NOTIFY_CN, SIMULATOR_CN,
            *(rooftop_identity(r.id) for r in site.rooftops)]


def _sensors(site: SiteConfig) -> list[tuple[str, str, str]]:
    """(rooftop, kind, sensor id) of every configured sensor."""
    return ([(c.rooftop, "camera", c.id) for c in site.cameras]
            + [(r.rooftop, "radar", r.id) for r in site.all_radars])


def _rule(rid: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": key_exprs}


def build_access_control(site: SiteConfig) -> dict[str, Any]:
    """The router's ``access_control`` section for ``site`` (default deny)."""
    name = site.site.name
    everything = [f"{keys.ROOT}/{name}/**"]
    fusion_own = [f"{keys.ROOT}/{name}/fusion/**"]
    # zenoh.ext advanced pub/sub (history recovery) uses '@adv' chunks, which '**' never matches
    fusion_adv = [f"{keys.ROOT}/{name}/fusion/*/@adv/**"]
    interop_own = [f"{keys.ROOT}/{name}/interop/**"]
    notify_own = [f"{keys.ROOT}/{name}/notify/**"]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    for roof in site.rooftops:
        mine = [s for s in _sensors(site) if s[0] == roof.id]
        if not mine:
            continue
        prefix = [f"{keys.presence(name, r, k, s)}/**" for r, k, s in mine]
        tokens = [keys.presence(name, r, k, s) for r, k, s in mine]
        status = [keys.status(name, r, k, s) for r, k, s in mine]
        frames = [keys.frames(name, r, k, s) for r, k, s in mine]
        rid = f"roof_{roof.id}"
        rules += [
            _rule(f"{rid}_put", ["ingress"], _PUT, prefix),
            _rule(f"{rid}_token", ["ingress"], ["liveliness_token"], tokens),
            _rule(f"{rid}_serve", ["ingress"], ["declare_queryable", "reply"], status),
            _rule(f"{rid}_queried", ["egress"], ["query"], status),
            _rule(f"{rid}_frames_sub", ["ingress"], ["declare_subscriber"], frames),
            _rule(f"{rid}_frames_in", ["egress"], ["put"], frames),
            # write-side filtering: a publisher sends only once it has learnt of a matching
            # subscriber, so the router must forward subscriber declarations to it (egress
            # declarations must be INCLUDED in the rule's keys: fusion's wildcard subscription is
            # not inside this rooftop's prefix, so the whole site is named; it reveals no data)
            _rule(f"{rid}_matching", ["egress"], ["declare_subscriber"], everything),
        ]
        subjects.append({"id": rid, "cert_common_names": [rooftop_identity(roof.id)]})
        policies.append({"id": rid, "rules": [r["id"] for r in rules if r["id"].startswith(rid + "_")],
                         "subjects": [rid]})

    rules += [
        _rule("fusion_put", ["ingress"], _PUT + ["liveliness_token", "declare_queryable", "reply"],
              fusion_own + fusion_adv),
        _rule("fusion_queried", ["egress"], ["query"], fusion_own + fusion_adv),
        _rule("fusion_read_in", ["ingress"], _READ_IN, everything),
        _rule("fusion_read_out", ["egress"], _READ_OUT + _MATCHING, everything),
        # ops (doctor) may subscribe to everything; the alerts CLI only to fusion's output, so a
        # CLI frozen in a terminal (Ctrl-Z) can never hold up the BLOCK detection stream
        _rule("ro_read_in", ["ingress"], _READ_IN, everything + fusion_adv),
        _rule("alerts_read_in", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query", "query"],
              everything + fusion_adv),
        _rule("alerts_sub", ["ingress"], ["declare_subscriber"], fusion_own + fusion_adv),
        _rule("ro_read_out", ["egress"], _READ_OUT + ["declare_queryable"], everything + fusion_adv),
        # acknowledgements: only the operator puts on fusion/ack, and learns of fusion's subscriber there
        _rule("operator_ack", ["ingress"], ["put"], [keys.fusion(name, "ack")]),
        _rule("operator_matching", ["egress"], ["declare_subscriber"], [keys.fusion(name, "ack")]),
        _rule("operator_snapshots", ["ingress"], ["declare_subscriber"], [keys.all_snapshots(name)]),
        # the outward bridges' own keys: status queryables, service tokens, sapient out's look_at cues
        _rule("interop_own", ["ingress"], _PUT + ["liveliness_token", "declare_queryable", "reply"], interop_own),
        _rule("interop_queried", ["egress"], ["query"], interop_own),
        _rule("interop_matching", ["egress"], ["declare_subscriber"], everything),
        # the notify service's own keys: its status queryable and service token (it puts nothing on the bus)
        _rule("notify_own", ["ingress"], ["liveliness_token", "declare_queryable", "reply"], notify_own),
        _rule("notify_queried", ["egress"], ["query"], notify_own),
        _rule("sim_frames", ["ingress"], ["put"], [keys.frames(name, r, k, s) for r, k, s in _sensors(site)]),
        _rule("sim_matching", ["egress"], ["declare_subscriber"], everything),
    ]
    subjects += [
        {"id": "fusion", "cert_common_names": [FUSION_CN]},
        {"id": "ops", "cert_common_names": [OPS_CN]},
        {"id": "alerts", "cert_common_names": [ALERTS_CN]},
        {"id": "operator", "cert_common_names": [OPERATOR_CN]},
        {"id": "interop", "cert_common_names": [INTEROP_CN]},
        {"id": "notify", "cert_common_names": [NOTIFY_CN]},
        {"id": "simulator", "cert_common_names": [SIMULATOR_CN]},
    ]
    policies += [
        {"id": "fusion", "rules": ["fusion_put", "fusion_queried", "fusion_read_in", "fusion_read_out"],
         "subjects": ["fusion"]},
        {"id": "ops", "rules": ["ro_read_in", "ro_read_out"], "subjects": ["ops"]},
        {"id": "alerts", "rules": ["alerts_read_in", "alerts_sub", "ro_read_out"], "subjects": ["alerts"]},
        {"id": "operator", "rules": ["alerts_read_in", "alerts_sub", "ro_read_out", "operator_ack",
                                     "operator_matching", "operator_snapshots"], "subjects": ["operator"]},
        {"id": "interop", "rules": ["alerts_read_in", "alerts_sub", "ro_read_out", "interop_own", "interop_queried",
                                    "interop_matching"], "subjects": ["interop"]},
        {"id": "notify", "rules": ["alerts_read_in", "alerts_sub", "ro_read_out", "notify_own", "notify_queried"],
         "subjects": ["notify"]},
        {"id": "simulator", "rules": ["sim_frames", "sim_matching"], "subjects": ["simulator"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def build_router_config(site: SiteConfig, listen: list[str] | None = None,
                        certs_dir: str | None = None) -> dict[str, Any]:
    """A whole router configuration (Zenoh JSON5 schema) with TLS and the site's ACL.

    TLS files come from the site's ``[bus.tls]``, or ``certs_dir`` (the layout of
    ``uavfuse certs init``: ``ca.crt``, ``router.crt``, ``router.key``) when given.
    """
    bus = site.bus
    conf: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen or bus.connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": bus.lease_ms}}},
        "access_control": build_access_control(site),
    }
    if certs_dir is not None:
        d = certs_dir.rstrip("/")
        conf["transport"]["link"]["tls"] = {
            "root_ca_certificate": f"{d}/ca.crt", "enable_mtls": True,
            "listen_private_key": f"{d}/{ROUTER_CN}.key", "listen_certificate": f"{d}/{ROUTER_CN}.crt"}
    elif bus.tls is not None:
        conf["transport"]["link"]["tls"] = {
            "root_ca_certificate": bus.tls.root_ca_certificate, "enable_mtls": bus.tls.enable_mtls,
            "listen_private_key": bus.tls.private_key, "listen_certificate": bus.tls.certificate}
    return conf


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", choices=["acl"], help="what to generate")
    p.add_argument("--site", required=True, help="site configuration TOML")
    p.add_argument("--out", help="file to write (default: stdout)")
    p.add_argument("--format", choices=["acl", "router"], default="acl",
                   help="acl: the access_control object for `uavfuse router --acl`; router: a full router config")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="router listen endpoints for --format router (default: the site's bus.connect)")
    p.add_argument("--certs", default=None, metavar="DIR",
                   help="for --format router: take TLS files from DIR (ca.crt, router.crt, router.key)")


def run(args: argparse.Namespace) -> int:
    try:
        site = load_site(args.site)
    except ConfigError as err:
        print(str(err), file=sys.stderr)
        return exitcodes.BAD_CONFIG
    doc = build_access_control(site) if args.format == "acl" else build_router_config(site, args.listen, args.certs)
    text = json.dumps(doc, indent=2) + "\n"
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
        print(f"wrote {args.out} ({len(doc.get('rules', doc.get('access_control', {}).get('rules', [])))} rules, "
              f"identities: {', '.join(identities(site))})", file=sys.stderr)
    else:
        sys.stdout.write(text)
    if site.bus.tls is None and not args.certs:
        print("note: the site has no [bus.tls]; access control keyed on certificate names needs mutual TLS",
              file=sys.stderr)
    return exitcodes.OK
