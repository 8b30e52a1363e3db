#!/usr/bin/env bash
# Make a private CA and one certificate per PABAL identity for mutual TLS with per-role access
# control.
#
#   deploy/make-certs.sh OUT_DIR HOST [HOST ...]
#
# Each HOST is a DNS name or an IP address; every certificate is valid for all of them (and for
# localhost and 127.0.0.1). Writes OUT_DIR/ca.pem (share it), OUT_DIR/ca.key (keep it off the
# nodes), and OUT_DIR/<identity>.pem + .key, common name pabal-<identity>, for each identity:
# router, launcher, monitor, owner, learner, buffer, actor, evaluator. Copy to each node the
# certificates of what it runs (every node runs a launcher; the leader also the router). Point
# the cluster file at them with {role}, which each process fills in with its identity:
#
#   cluster:
#     listen: ["tls/10.0.0.1:7447"]
#     tls: {ca: /etc/pabal/tls/ca.pem, cert: "/etc/pabal/tls/{role}.pem",
#           key: "/etc/pabal/tls/{role}.key"}
#
# A peer whose certificate was not signed by this CA cannot connect; one that was may use only
# the channels of the identity its certificate names (pabal/transport/acl.py, deploy/README.md).
set -euo pipefail

IDENTITIES="router launcher monitor owner learner buffer actor evaluator"

if [ "$#" -lt 2 ]; then
  echo "usage: $0 OUT_DIR HOST [HOST ...]" >&2
  exit 2
fi
out=$1
shift
command -v openssl >/dev/null || { echo "$0: openssl is required" >&2; exit 2; }
mkdir -p "$out"
umask 077

san="DNS:localhost,IP:127.0.0.1"
for host in "$@"; do
  if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then san="$san,IP:$host"; else san="$san,DNS:$host"; fi
done

openssl req -x509 -newkey rsa:3072 -nodes -days 3650 -subj "/CN=pabal-ca" \
  -keyout "$out/ca.key" -out "$out/ca.pem" 2>/dev/null
printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n' "$san" > "$out/ext"
for identity in $IDENTITIES; do
  openssl req -newkey rsa:2048 -nodes -subj "/CN=pabal-$identity" \
    -keyout "$out/$identity.key" -out "$out/$identity.csr" 2>/dev/null
  openssl x509 -req -in "$out/$identity.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
    -CAcreateserial -days 3650 -extfile "$out/ext" -out "$out/$identity.pem" 2>/dev/null
  rm -f "$out/$identity.csr"
  chmod 644 "$out/$identity.pem"
done
rm -f "$out/ext" "$out/ca.srl"
chmod 644 "$out/ca.pem"
echo "wrote $out/ca.pem and a certificate per identity ($IDENTITIES), valid for $san"
