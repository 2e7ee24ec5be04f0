#!/usr/bin/env bash
# Certificates for the secure profile (mutual TLS), made with openssl:
#   deploy/secure/make-certs.sh OUT_DIR ROUTER_HOST [NAME ...]
# OUT_DIR/ca.pem, ca.key        the site's own CA (keep ca.key off the agents' hosts)
# OUT_DIR/router.pem, .key      the router; its SAN is ROUTER_HOST (an IP address or a DNS name)
# OUT_DIR/NAME.pem, NAME.key    one per agent; the certificate's CN is NAME, the name the
#                               router's access control knows it by (rsu-1, cloud, icv-1, recorder, ...)
# Keys are EC P-256, certificates valid for DAYS (default 30) days. Existing files are kept.
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "Error: usage: $0 OUT_DIR ROUTER_HOST [NAME ...]" >&2
  exit 2
fi
out=$1 host=$2
shift 2
days=${DAYS:-30}
mkdir -p "$out"
cd "$out"
umask 077
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
if [ ! -f ca.pem ]; then
  key ca.key
  openssl req -x509 -new -key ca.key -sha256 -days "$days" -subj "/CN=vrc-site-ca" -out ca.pem \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi
case $host in
  *[!0-9.]*) san="DNS:$host" ;;
  *) san="IP:$host" ;;
esac
sign() {  # name, CN, extensions
  local name=$1 cn=$2 ext=$3
  [ -f "$name.pem" ] && return 0
  key "$name.key"
  openssl req -new -key "$name.key" -subj "/CN=$cn" -out "$name.csr" 2>/dev/null
  printf '%s\n' "$ext" > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -sha256 -days "$days" \
    -extfile "$name.ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
}
sign router router "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$san,DNS:localhost"
for name in "$@"; do
  case $name in
    *[!A-Za-z0-9_.-]*|"") echo "Error: $name is not a valid agent id" >&2; exit 2 ;;
  esac
  sign "$name" "$name" "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=clientAuth"
done
rm -f ca.srl
echo "certificates in $out: ca router $*"
