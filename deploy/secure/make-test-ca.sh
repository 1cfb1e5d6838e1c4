#!/bin/sh
# A test certificate authority and one certificate per name, for trying TLS and
# mutual TLS on a lab network. Not for production: the CA key is unencrypted.
#
#   deploy/secure/make-test-ca.sh OUTDIR NAME...
#   deploy/secure/make-test-ca.sh certs router coordinator operator agent-1 agent-2
#
# Writes OUTDIR/ca.pem (give it to every process) and OUTDIR/NAME.pem, OUTDIR/NAME.key
# per NAME; the CA key goes apart, to $DILIC_CA_DIR (default OUTDIR.ca/ca.key), so
# that the folder dilic lockdown reads and the hosts receive never holds it.
# Certificates by role:
#   router: the only server certificate (extended key usage serverAuth), with the
#           router's names as subject alternative names: localhost, 127.0.0.1 and
#           the hosts in $DILIC_CERT_HOSTS (e.g. DILIC_CERT_HOSTS="10.0.0.1 hub.lab"),
#           which the clients check when they connect;
#   every other NAME (coordinator, operator, agent-I): a client certificate
#           (clientAuth only, no host names), so that no member can serve as the
#           router: a client refuses it.
# Each certificate's common name is NAME (the access list's subject). Running it
# again keeps the CA and remakes only missing certificates.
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

cadir=${DILIC_CA_DIR:-${out%/}.ca}
cakey=$cadir/ca.key
if [ -f "$out/ca.key" ] && [ ! -f "$cakey" ]; then  # a CA made by an older version of this script
    mkdir -p "$cadir"
    mv "$out/ca.key" "$cakey"
    echo "moved the CA key out of $out, to $cakey"
fi
if [ ! -f "$out/ca.pem" ]; then
    mkdir -p "$cadir"
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
        -subj "/CN=dilic test CA" -keyout "$cakey" -out "$out/ca.pem" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
    chmod 644 "$out/ca.pem"
    echo "made $out/ca.pem (its key: $cakey)"
fi

for name in "$@"; do
    case $name in
        *[!A-Za-z0-9._-]*|"") echo "error: '$name' is not a plain name (letters, digits, . _ -)" >&2; exit 2 ;;
    esac
    [ -f "$out/$name.pem" ] && continue
    ext=$(mktemp)
    if [ "$name" = router ]; then
        san="DNS:localhost,IP:127.0.0.1"
        for h in ${DILIC_CERT_HOSTS:-}; do
            case $h in
                *[!0-9.]*) san="$san,DNS:$h" ;;
                *) san="$san,IP:$h" ;;
            esac
        done
        printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\nsubjectAltName=%s\n' "$san" > "$ext"
    else
        printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=clientAuth\n' > "$ext"
    fi
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$name" \
        -keyout "$out/$name.key" -out "$out/$name.csr" 2>/dev/null
    openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$cakey" -CAserial "$cadir/ca.srl" -CAcreateserial \
        -days "$days" -extfile "$ext" -out "$out/$name.pem" 2>/dev/null
    rm -f "$ext" "$out/$name.csr"
    chmod 644 "$out/$name.pem"
    echo "made $out/$name.pem"
done
