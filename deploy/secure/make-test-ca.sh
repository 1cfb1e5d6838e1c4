#!/bin/sh
# A test certificate authority and one certificate per name, for trying TLS and
# mutual TLS on a lab network. Not for production: the CA key sits beside the
# certificates, unencrypted.
#
#   deploy/secure/make-test-ca.sh OUTDIR NAME...
#   deploy/secure/make-test-ca.sh certs router coordinator operator agent-1 agent-2
#
# Writes OUTDIR/ca.pem (give it to every process), OUTDIR/ca.key (keep it off
# the robots), and OUTDIR/NAME.pem, OUTDIR/NAME.key per NAME. Each certificate's
# common name is NAME (the ACL's subject); its subject alternative names are
# NAME, localhost and 127.0.0.1, plus the hosts in $DILIC_CERT_HOSTS
# (e.g. DILIC_CERT_HOSTS="10.0.0.1 hub.lab"), so a client can check the router's
# name. Running it again keeps the CA and remakes only missing certificates.
set -eu

if [ "$#" -lt 2 ]; then
    echo "usage: $0 OUTDIR NAME... (e.g. $0 certs router coordinator operator agent-1 agent-2)" >&2
    exit 2
fi
command -v openssl >/dev/null || { echo "error: openssl is not installed; install it (apt install openssl)" >&2; exit 1; }
out=$1
shift
mkdir -p "$out"
umask 077
days=${DILIC_CERT_DAYS:-365}

if [ ! -f "$out/ca.pem" ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
        -subj "/CN=dilic test CA" -keyout "$out/ca.key" -out "$out/ca.pem" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
    chmod 644 "$out/ca.pem"
    echo "made $out/ca.pem"
fi

for name in "$@"; do
    case $name in
        *[!A-Za-z0-9._-]*|"") echo "error: '$name' is not a plain name (letters, digits, . _ -)" >&2; exit 2 ;;
    esac
    [ -f "$out/$name.pem" ] && continue
    san="DNS:$name,DNS:localhost,IP:127.0.0.1"
    for h in ${DILIC_CERT_HOSTS:-}; do
        case $h in
            *[!0-9.]*) san="$san,DNS:$h" ;;
            *) san="$san,IP:$h" ;;
        esac
    done
    ext=$(mktemp)
    printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' "$san" > "$ext"
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$name" \
        -keyout "$out/$name.key" -out "$out/$name.csr" 2>/dev/null
    openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
        -days "$days" -extfile "$ext" -out "$out/$name.pem" 2>/dev/null
    rm -f "$ext" "$out/$name.csr"
    chmod 644 "$out/$name.pem"
    echo "made $out/$name.pem"
done
