#!/usr/bin/env bash
# Zenoh over TLS, end to end on this host: builds the binaries with the
# `tls` feature (into target/tls, so the default build stays as it is),
# makes a throwaway CA and a certificate for 127.0.0.1 with openssl, and
# runs the narrow passage with the coordinator's router listening on
# tls/127.0.0.1:PORT and the spawned robots connecting through it with the
# CA. The digest must equal `coordinator simulate`'s.
#
#   scripts/zenoh_tls_check.sh [--no-build]
#
# One configuration file serves both ends (the router reads the listen_*
# keys, the clients root_ca_certificate); `docs/zenoh.md` says how to split
# it for real hosts. The certificates go in a temporary directory, removed
# at the end.
# Exit: 0 when the digests match, 1 when not, 2 for bad arguments,
# 77 without openssl.
set -euo pipefail
cd "$(dirname "$0")/.."
build=1
case "${1:-}" in
  --no-build) build=0 ;;
  "") ;;
  *) echo "zenoh_tls_check.sh: unknown argument $1 (see --help in the script)" >&2; exit 2 ;;
esac
command -v openssl >/dev/null || { echo "zenoh_tls_check.sh: openssl is not installed" >&2; exit 77; }
target=target/tls
[ "$build" = 1 ] && CARGO_TARGET_DIR="$target" cargo build --release --quiet \
  -p coordinator -p robot-agent --features coordinator/tls,robot-agent/tls
B="$target/release"
d=$(mktemp -d /tmp/fpf-tls.XXXXXX)
trap 'rm -rf "$d"' EXIT

openssl req -x509 -newkey rsa:2048 -nodes -keyout "$d/ca.key" -out "$d/ca.pem" \
  -days 1 -subj "/CN=fpf-check-ca" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -keyout "$d/router.key" -out "$d/router.csr" \
  -subj "/CN=localhost" 2>/dev/null
printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\n' > "$d/ext.cnf"
openssl x509 -req -in "$d/router.csr" -CA "$d/ca.pem" -CAkey "$d/ca.key" -CAcreateserial \
  -out "$d/router.pem" -days 1 -extfile "$d/ext.cnf" 2>/dev/null
cat > "$d/tls.json5" <<EOF
{
  transport: { link: { tls: {
    root_ca_certificate: "$d/ca.pem",
    listen_certificate: "$d/router.pem",
    listen_private_key: "$d/router.key",
  } } },
}
EOF

port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
sc=scenarios/narrow_passage.toml
"$B/coordinator" simulate "$sc" --out "$d/ref" --no-trace --quiet >/dev/null
"$B/coordinator" run "$sc" --out "$d/run" --spawn --no-trace --quiet \
  --transport zenoh --listen "tls/127.0.0.1:$port" --zenoh-config "$d/tls.json5"
python3 - "$d" <<'PY'
import json, sys
d = sys.argv[1]
ref = json.load(open(f"{d}/ref/metrics.json"))["trace_digest"]
run = json.load(open(f"{d}/run/metrics.json"))["trace_digest"]
print(json.dumps({"transport": "zenoh over tls", "digest": run, "reference_digest": ref}))
sys.exit(0 if run == ref else 1)
PY
