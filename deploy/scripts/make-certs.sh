#!/bin/sh
# Make everything the two routers need to trust each other and their local processes:
# a CA, the aircraft's and the ground's certificates (EC P-256), and the logins.
#
# Usage: make-certs.sh DIR [AIRCRAFT_ADDRESS ...]      (needs openssl)
#
#   AIRCRAFT_ADDRESS: the addresses (IP or DNS name) the ground router dials, i.e. the host
#   part of `connect` in ground-router.json5 (default 10.10.0.1). The aircraft certificate
#   names them (subjectAltName) and the ground verifies the name on connect. The name
#   uavnav-aircraft is always included.
#
# Result (copy each side's directory to /etc/uavnav/ on that machine):
#   DIR/ca.key                      the CA's key: keep it offline, it is not needed to run
#   DIR/aircraft/tls/ca.pem, aircraft.pem, aircraft.key
#   DIR/aircraft/zenoh-users.txt    logins the aircraft router accepts: local, ground
#   DIR/aircraft/local-login        the login of the aircraft's own processes (user local)
#   DIR/ground/tls/ca.pem, ground.pem, ground.key      (certificate CN uavnav-ground)
#   DIR/ground/zenoh-users.txt      logins the ground router accepts: local
#   DIR/ground/local-login          the login of the ground tools (user local)
#   DIR/ground/radio-login          the ground router's login on the aircraft (user ground)
set -eu
d=${1:?usage: make-certs.sh DIR [AIRCRAFT_ADDRESS ...]}
shift
[ $# -gt 0 ] || set -- 10.10.0.1
umask 077
mkdir -p "$d/aircraft/tls" "$d/ground/tls"
cd "$d"

ec="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
# shellcheck disable=SC2086
openssl req -x509 $ec -days 3650 -subj "/CN=uavnav-ca" -keyout ca.key -out ca.pem 2>/dev/null

san="DNS:uavnav-aircraft"
for a in "$@"; do
  case "$a" in
    *[!0-9.]* | "") case "$a" in *:*) san="$san,IP:$a" ;; *) san="$san,DNS:$a" ;; esac ;;
    *) san="$san,IP:$a" ;;
  esac
done

# cert NAME CN SAN EKU
cert() {
  # shellcheck disable=SC2086
  openssl req $ec -subj "/CN=$2" -keyout "$1.key" -out "$1.csr" 2>/dev/null
  printf 'subjectAltName=%s\nextendedKeyUsage=%s\nkeyUsage=digitalSignature\nbasicConstraints=CA:FALSE\n' "$3" "$4" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days 3650 \
    -extfile "$1.ext" -out "$1.pem" 2>/dev/null
  rm "$1.csr" "$1.ext"
}
cert aircraft uavnav-aircraft "$san" serverAuth
cert ground uavnav-ground "DNS:uavnav-ground" clientAuth
rm -f ca.srl

mv aircraft.pem aircraft.key aircraft/tls/
mv ground.pem ground.key ground/tls/
cp ca.pem aircraft/tls/
mv ca.pem ground/tls/

pw() { openssl rand -hex 16; }
login() { printf '%s:%s\n' "$1" "$2"; }
pa=$(pw)   # aircraft processes
pg=$(pw)   # the ground router on the aircraft
pt=$(pw)   # ground tools on the ground router
printf 'local:%s\nground:%s\n' "$pa" "$pg" > aircraft/zenoh-users.txt
login local "$pa" > aircraft/local-login
printf 'local:%s\n' "$pt" > ground/zenoh-users.txt
login local "$pt" > ground/local-login
login ground "$pg" > ground/radio-login

echo "aircraft certificate names: $san"
echo "copy $d/aircraft/ to the aircraft's /etc/uavnav/ and $d/ground/ to the ground's /etc/uavnav/; keep $d/ca.key offline"
