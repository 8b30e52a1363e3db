"""Per-role authorization: the Zenoh router's access control, derived from `CHANNELS`.

With per-role certificates (`cluster.tls.cert` naming `{role}`: deploy/make-certs.sh issues
`pabal-<identity>` common names) the router denies by default and lets each identity send only
what its channels' `senders` name and subscribe only to what their `receivers` name: an
actor's certificate cannot publish weights or gradients. The monitor's may subscribe to every
channel and publish nothing.
The owner's process may host learner 0 (`pabal.config.processes`), so the owner's identity
also has the learner's rights.
"""

from __future__ import annotations

from typing import Any

from pabal.transport.channels import CHANNELS, IDENTITIES, Channel
from pabal.transport.keys import ROOT

# Identities whose process may also host these roles.
HOSTS: dict[str, tuple[str, ...]] = {"owner": ("learner",)}
# Observers, who may subscribe to every published channel and send nothing.
OBSERVERS = ("monitor",)

# (flow, message) pairs each side of a channel needs. A sender also hears of subscribers
# (declare_subscriber, egress), which its publisher's matching status is built from.
PUBLISH = (("ingress", "put"), ("egress", "declare_subscriber"))
SUBSCRIBE = (("ingress", "declare_subscriber"), ("egress", "put"))
ASK = (("ingress", "query"), ("egress", "reply"), ("egress", "declare_queryable"))
ANSWER = (("ingress", "declare_queryable"), ("egress", "query"), ("ingress", "reply"))


def common_name(identity: str) -> str:
    return f"pabal-{identity}"


def channel_keys(channel: Channel) -> list[str]:
    """The channel's keys in every run: pabal/<run>/<channel> and everything below it."""
    return [f"{ROOT}/*/{channel.value}", f"{ROOT}/*/{channel.value}/**"]


def grants(identity: str) -> dict[Channel, tuple[tuple[str, str], ...]]:
    """The (flow, message) pairs `identity` may use on each channel it takes part in."""
    roles = {identity, *HOSTS.get(identity, ())}
    out: dict[Channel, tuple[tuple[str, str], ...]] = {}
    for channel, spec in CHANNELS.items():
        sends = roles & set(spec.senders)
        hears = bool(roles & set(spec.receivers)) or (identity in OBSERVERS and spec.reply is None)
        pairs: tuple[tuple[str, str], ...] = ()
        if sends:
            pairs += ASK if spec.reply else PUBLISH
        if hears:
            pairs += ANSWER if spec.reply else SUBSCRIBE
        if pairs:
            out[channel] = pairs
    return out


def access_control() -> dict[str, Any]:
    """The router's `access_control` section: deny by default, allow what `grants` names."""
    rules, subjects, policies = [], [], []
    for identity in IDENTITIES:
        subjects.append({"id": identity, "cert_common_names": [common_name(identity)]})
        ids = []
        for channel, pairs in grants(identity).items():
            for flow, message in pairs:
                rule_id = f"{identity} {flow} {message} {channel.value}"
                rules.append(
                    {
                        "id": rule_id,
                        "permission": "allow",
                        "flows": [flow],
                        "messages": [message],
                        "key_exprs": channel_keys(channel),
                    }
                )
                ids.append(rule_id)
        policies.append({"rules": ids, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
