"""Per-role authorization, derived from the channel table; per-role certificate paths."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from pabal.config import TlsConfig
from pabal.transport.acl import access_control, common_name, grants
from pabal.transport.base import Channel
from pabal.transport.channels import CHANNELS, IDENTITIES


def sends(identity: str) -> set[Channel]:
    """The channels `identity` may put on or query."""
    return {
        channel
        for channel, pairs in grants(identity).items()
        if ("ingress", "put") in pairs or ("ingress", "query") in pairs
    }


def test_each_identity_sends_only_its_channels():
    assert sends("actor") == {Channel.TRANSITIONS, Channel.EPISODES, Channel.HEARTBEAT}
    assert sends("learner") == {
        Channel.BATCH,
        Channel.GRADIENTS,
        Channel.READY,
        Channel.HEARTBEAT,
    }
    # The owner's process hosts learner 0: it also asks buffers for batches.
    assert sends("owner") == {
        Channel.WEIGHTS,
        Channel.POLICY,
        Channel.GROUP,
        Channel.HEARTBEAT,
        Channel.BATCH,
        Channel.GRADIENTS,
        Channel.READY,
    }
    assert sends("launcher") == {Channel.CONTROL}
    assert sends("monitor") == set()


def test_every_sender_and_receiver_of_every_channel_is_granted():
    for channel, spec in CHANNELS.items():
        send = ("ingress", "query") if spec.reply else ("ingress", "put")
        hear = ("ingress", "declare_queryable") if spec.reply else ("ingress", "declare_subscriber")
        for identity in spec.senders:
            assert send in grants(identity)[channel], (identity, channel)
        for identity in spec.receivers:
            assert hear in grants(identity)[channel], (identity, channel)


def test_the_router_config_denies_by_default_with_a_subject_per_identity():
    acl = access_control()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {i: [common_name(i)] for i in IDENTITIES}
    ids = {r["id"] for r in acl["rules"]}
    assert len(ids) == len(acl["rules"])  # unique
    assert all(set(p["rules"]) <= ids for p in acl["policies"])
    actor_rules = next(p["rules"] for p in acl["policies"] if p["subjects"] == ["actor"])
    puts = [r for r in acl["rules"] if r["id"] in actor_rules and r["messages"] == ["put"]]
    assert {k for r in puts if r["flows"] == ["ingress"] for k in r["key_exprs"]} == {
        "pabal/*/transitions",
        "pabal/*/transitions/**",
        "pabal/*/episodes",
        "pabal/*/episodes/**",
        "pabal/*/heartbeat",
        "pabal/*/heartbeat/**",
    }


def test_per_role_certificate_paths():
    tls = TlsConfig(ca="ca.pem", cert="certs/{role}.pem", key="certs/{role}.key")
    assert tls.per_role and tls.files("actor") == (Path("certs/actor.pem"), Path("certs/actor.key"))
    one = TlsConfig(ca="ca.pem", cert="node.pem", key="node.key")
    assert not one.per_role and one.files("actor") == (Path("node.pem"), Path("node.key"))
    with pytest.raises(ValidationError, match="both name"):
        TlsConfig(ca="ca.pem", cert="{role}.pem", key="node.key")
