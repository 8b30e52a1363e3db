#!/usr/bin/env bash
# Make a private CA and one certificate per host for PABAL's mutual TLS.
#
#   deploy/make-certs.sh OUT_DIR HOST [HOST ...]
#
# Each HOST is a DNS name or an IP address; every certificate is valid for all of them
# (and for localhost and 127.0.0.1), so one certificate set serves every node of a cluster.
# Writes OUT_DIR/ca.pem (share it), OUT_DIR/ca.key (keep it off the nodes), and
# OUT_DIR/node.pem + OUT_DIR/node.key (copy to every node). Point the cluster file at them:
#
#   cluster:
#     listen: ["tls/10.0.0.1:7447"]
#     tls: {ca: /etc/pabal/tls/ca.pem, cert: /etc/pabal/tls/node.pem, key: /etc/pabal/tls/node.key}
#
# A peer whose certificate was not signed by this CA cannot connect.
set -euo pipefail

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
openssl req -newkey rsa:3072 -nodes -subj "/CN=pabal-node" \
  -keyout "$out/node.key" -out "$out/node.csr" 2>/dev/null
printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n' "$san" > "$out/node.ext"
openssl x509 -req -in "$out/node.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
  -CAcreateserial -days 3650 -extfile "$out/node.ext" -out "$out/node.pem" 2>/dev/null
rm -f "$out/node.csr" "$out/node.ext" "$out/ca.srl"
chmod 644 "$out/ca.pem" "$out/node.pem"
echo "wrote $out/ca.pem, $out/node.pem, $out/node.key (valid for $san)"
