#!/bin/sh
# Makes the certificates of `link`'s unit tests of agent hosts' certificates (src/hostauth.rs),
# valid for 100 years: a CA and another CA, the world's (IP:127.0.0.1), hosts named in their CN
# and a DNS subjectAltName (hostb, hostc), in the CN only (hostd), in a DNS subjectAltName only
# (hoste), with an Ed25519 key (hostf), an RSA key (hostg), a certificate for server use only
# (hosth), and `rogue`, which names hostb but is signed by the other CA. Run it here to make them
# again: `sh make-certs.sh`. Test material only: these keys are public.
set -eu
cd "$(dirname "$0")"
days=36500
ec="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
for ca in ca other-ca; do
    # shellcheck disable=SC2086
    openssl req -x509 $ec -keyout $ca.key -out $ca.pem -days $days -subj "/CN=cogswarm test $ca" 2>/dev/null
done
leaf() { # name ca cn ext key-options
    name=$1 ca=$2 cn=$3 ext=$4; shift 4
    # shellcheck disable=SC2068
    openssl req $@ -nodes -keyout "$name.key" -out "$name.csr" -subj "/CN=$cn" 2>/dev/null
    printf '%s\n' "$ext" > "$name.ext"
    openssl x509 -req -in "$name.csr" -CA "$ca.pem" -CAkey "$ca.key" -CAcreateserial \
        -out "$name.pem" -days $days -extfile "$name.ext" 2>/dev/null
    rm -f "$name.csr" "$name.ext"
}
p256="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1"
leaf world ca world "subjectAltName=IP:127.0.0.1,DNS:world" $p256
leaf hostb ca hostb "subjectAltName=DNS:hostb" $p256
leaf hostc ca hostc "subjectAltName=DNS:hostc" $p256
leaf hostd ca hostd "basicConstraints=CA:FALSE" $p256
leaf hoste ca somebody "subjectAltName=DNS:hoste" $p256
leaf hostf ca hostf "subjectAltName=DNS:hostf" -newkey ed25519
leaf hostg ca hostg "subjectAltName=DNS:hostg" -newkey rsa:2048
leaf hosth ca hosth "subjectAltName=DNS:hosth
extendedKeyUsage=serverAuth" $p256
leaf rogue other-ca hostb "subjectAltName=DNS:hostb" $p256
rm -f ./*.srl ca.key other-ca.key
