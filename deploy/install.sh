#!/bin/sh
# Installs haptop on this host: binaries, systemd units, configuration,
# the haptop system user, the link's keys directory and the udev rules.
#
#   sudo deploy/install.sh vehicle [--generate-keys] [--san HOST]...
#   sudo deploy/install.sh ground  [--generate-keys] [--san HOST]...
#
# The units installed are those `haptop config units --profile <host>`
# generates from the host file: on the vehicle haptop@{laser,avoidance,
# trajectory,controller,uav-link}.service and haptop-supervisor.service
# (`haptop monitor`, systemd mode); on the ground station
# haptop@{haptic,gs-link}.service. Each haptop@<name> runs
# $PREFIX/bin/haptop-<name>; the supervisor runs $PREFIX/bin/haptop.
#
# The WiFi link needs credentials in /etc/haptop/keys (mode 0700, owner
# haptop): ca.pem and this host's certificate and private key (vehicle:
# uav.pem, uav.key; ground: gs.pem, gs.key; keys mode 0600). Make them once
# for the installation with `haptop keys` on one machine and copy each
# host's files, or let this script do it with --generate-keys: it installs
# this host's files and leaves the other host's in $PEER_KEYS_DIR (mode
# 0700) to copy over. --san HOST adds a name or address of the vehicle to
# the certificates (the ground station verifies the name it dials); on the
# ground station the host of [link] endpoint is added by itself.
#
# Environment: PREFIX (default /usr/local), DESTDIR (staging root, default
# empty), BIN_DIR (built binaries, default target/release; build them first
# with `cargo build --release --workspace`), NO_SYSTEMCTL=1 (do not run
# systemctl/udevadm, e.g. when staging into DESTDIR), PEER_KEYS_DIR (where
# --generate-keys leaves the other host's credentials, default
# $DESTDIR/root/haptop-keys-for-<other host>).
set -eu

usage() {
  echo "usage: $0 vehicle|ground [--generate-keys] [--san HOST]..." >&2
  exit 2
}

profile=${1:-}
case "$profile" in
  vehicle) me=uav peer=gs peer_host=ground ;;
  ground) me=gs peer=uav peer_host=vehicle ;;
  *) usage ;;
esac
shift
generate_keys=0
sans=
while [ $# -gt 0 ]; do
  case "$1" in
    --generate-keys) generate_keys=1 ;;
    --san) [ $# -ge 2 ] || usage; sans="$sans --san $2"; shift ;;
    *) usage ;;
  esac
  shift
done

here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)
PREFIX=${PREFIX:-/usr/local}
DESTDIR=${DESTDIR:-}
BIN_DIR=${BIN_DIR:-$root/target/release}
units=$DESTDIR/etc/systemd/system
conf=$DESTDIR/etc/haptop
keys=$conf/keys
PEER_KEYS_DIR=${PEER_KEYS_DIR:-$DESTDIR/root/haptop-keys-for-$peer_host}
haptop="$BIN_DIR/haptop"

[ -x "$haptop" ] || { echo "$0: $haptop missing: run cargo build --release --workspace" >&2; exit 1; }

# The host file: an existing one is kept; check it either way.
host_file=$conf/$profile.toml
[ -e "$host_file" ] || host_file=$here/$profile.toml
"$haptop" config check "$host_file"

# The units, generated from the host file (its [loops], [devices],
# [domains] and [link]; each service reads its own parameters from the
# file with --config /etc/haptop/$profile.toml). With the shipped host file
# they are the committed deploy/haptop@*.service and
# deploy/haptop-supervisor.service.
gen=$(mktemp -d)
trap 'rm -rf "$gen"' EXIT
"$haptop" config units "$gen/units" --config "$host_file" --profile "$profile" >/dev/null
unit_names=$(cd "$gen/units" && ls)
bins=
for u in $unit_names; do
  case "$u" in
    haptop@*.service) b=haptop-${u#haptop@}; b=${b%.service} ;;
    *) continue ;; # haptop-supervisor.service runs haptop itself
  esac
  [ -x "$BIN_DIR/$b" ] || { echo "$0: $BIN_DIR/$b missing: run cargo build --release --workspace" >&2; exit 1; }
  bins="$bins $b"
done

# The user every haptop service runs as (one user: they share iceoryx2's
# shared memory); dialout for the serial devices.
if [ -z "$DESTDIR" ] && ! getent passwd haptop >/dev/null; then
  useradd --system --user-group --no-create-home --home-dir /nonexistent \
    --shell /usr/sbin/nologin --groups dialout haptop
fi

install -d "$DESTDIR$PREFIX/bin" "$units" "$conf" \
  "$DESTDIR/etc/udev/rules.d" "$DESTDIR$PREFIX/share/doc/haptop"
# The credentials: only haptop (the link, the controller's MAVLink key)
# reads them.
install -d -m 0700 "$keys"
install -m 0755 "$haptop" "$DESTDIR$PREFIX/bin/haptop"
for b in $bins; do
  install -m 0755 "$BIN_DIR/$b" "$DESTDIR$PREFIX/bin/$b"
done
if [ ! -e "$conf/$profile.toml" ]; then
  install -m 0644 "$here/$profile.toml" "$conf/$profile.toml"
fi
for u in $unit_names; do
  install -m 0644 "$gen/units/$u" "$units/$u"
done
install -m 0644 "$here/haptop.target" "$here/haptop-$profile.target" "$units/"
install -m 0644 "$here/99-haptop.rules" "$DESTDIR/etc/udev/rules.d/99-haptop.rules"
install -m 0644 "$here/README.md" "$DESTDIR$PREFIX/share/doc/haptop/README.md"

# The link credentials.
if [ "$generate_keys" = 1 ]; then
  if [ -e "$keys/$me.key" ] || [ -e "$keys/ca.pem" ]; then
    echo "$0: $keys already holds link credentials; remove them first to make a new set" >&2
    exit 1
  fi
  # The vehicle id and (ground) the vehicle's address, as the link reads them.
  effective=$("$BIN_DIR/haptop-$me-link" --config "$conf/$profile.toml" --print-config)
  vid=$(printf '%s\n' "$effective" | sed -n 's/^vehicle_id = "\(.*\)"$/\1/p')
  if [ "$profile" = ground ]; then
    host=$(printf '%s\n' "$effective" | sed -n 's/^endpoint = "quic\/\(.*\):[0-9]*.*"$/\1/p' | tr -d '[]')
    case "$host" in
      ""|0.0.0.0|::) echo "$0: note: [link] endpoint is not the vehicle's address yet; its name is not in the certificates" >&2 ;;
      *) sans="$sans --san $host" ;;
    esac
  elif [ -z "$sans" ]; then
    echo "$0: note: no --san: the vehicle's certificate names only localhost and 127.0.0.1; the ground station verifies the name it dials" >&2
  fi
  # shellcheck disable=SC2086 # $sans is a list of options
  "$haptop" keys --out "$gen/keys" --vehicle-id "$vid" $sans >/dev/null
  install -m 0644 "$gen/keys/ca.pem" "$gen/keys/$me.pem" "$keys/"
  install -m 0600 "$gen/keys/$me.key" "$keys/"
  install -d -m 0700 "$PEER_KEYS_DIR"
  install -m 0644 "$gen/keys/ca.pem" "$gen/keys/$peer.pem" "$PEER_KEYS_DIR/"
  install -m 0600 "$gen/keys/$peer.key" "$PEER_KEYS_DIR/"
  echo "link credentials for vehicle id $vid installed in $keys."
  echo "Copy the $peer_host's to it and delete them here:"
  echo "  scp $PEER_KEYS_DIR/* root@<$peer_host>:/etc/haptop/keys/   # then, there: chown haptop: /etc/haptop/keys/*; chmod 600 /etc/haptop/keys/$peer.key"
  echo "  rm -r $PEER_KEYS_DIR"
elif [ ! -e "$keys/$me.key" ]; then
  echo "no link credentials in $keys yet. Once per installation, on one machine:"
  echo "  haptop keys --out ./haptop-keys --vehicle-id <[link] vehicle_id> --san <the vehicle's address>"
  echo "then copy ca.pem, $me.pem and $me.key into $keys on this host (ca.pem, $peer.pem, $peer.key to the $peer_host);"
  echo "each $keys: owner haptop, mode 0700; the .key files mode 0600. Or rerun with --generate-keys."
fi

if [ -z "$DESTDIR" ]; then
  chown root:haptop "$conf" "$conf/$profile.toml"
  chown -R haptop:haptop "$keys"
  chmod 0700 "$keys"
fi

if [ -z "$DESTDIR" ] && [ "${NO_SYSTEMCTL:-0}" != 1 ]; then
  udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
  systemctl daemon-reload
  systemctl enable "haptop-$profile.target"
  for u in $unit_names; do systemctl enable "$u"; done
  echo "installed; start with: systemctl start haptop-$profile.target"
fi
