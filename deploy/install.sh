#!/bin/sh
# Installs haptop on this host: binaries, systemd units, configuration,
# the haptop system user and the udev rules.
#
#   sudo deploy/install.sh vehicle    # the vehicle's Atom computer
#   sudo deploy/install.sh ground     # the ground station
#
# Environment: PREFIX (default /usr/local), DESTDIR (staging root, default
# empty), BIN_DIR (built binaries, default target/release; build them first
# with `cargo build --release --workspace`), NO_SYSTEMCTL=1 (do not run
# systemctl/udevadm, e.g. when staging into DESTDIR).
set -eu

profile=${1:-}
case "$profile" in
  vehicle) services="laser avoidance trajectory controller" ;;
  ground) services="haptic" ;;
  *) echo "usage: $0 vehicle|ground" >&2; exit 2 ;;
esac

here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)
PREFIX=${PREFIX:-/usr/local}
DESTDIR=${DESTDIR:-}
BIN_DIR=${BIN_DIR:-$root/target/release}
units=$DESTDIR/etc/systemd/system
conf=$DESTDIR/etc/haptop

for s in $services; do
  [ -x "$BIN_DIR/haptop-$s" ] || { echo "$0: $BIN_DIR/haptop-$s missing: run cargo build --release --workspace" >&2; exit 1; }
done
[ -x "$BIN_DIR/haptop" ] || { echo "$0: $BIN_DIR/haptop missing" >&2; exit 1; }

# The user every haptop service runs as (one user: they share iceoryx2's
# shared memory); dialout for the serial devices.
if [ -z "$DESTDIR" ] && ! getent passwd haptop >/dev/null; then
  useradd --system --user-group --no-create-home --home-dir /nonexistent \
    --shell /usr/sbin/nologin --groups dialout haptop
fi

install -d "$DESTDIR$PREFIX/bin" "$units" "$conf" "$conf/keys" \
  "$DESTDIR/etc/udev/rules.d" "$DESTDIR$PREFIX/share/doc/haptop"
install -m 0755 "$BIN_DIR/haptop" "$DESTDIR$PREFIX/bin/haptop"
# Keep an existing host configuration; check it either way.
if [ ! -e "$conf/$profile.toml" ]; then
  install -m 0644 "$here/$profile.toml" "$conf/$profile.toml"
fi
"$BIN_DIR/haptop" config check "$conf/$profile.toml"

# The units, generated from the host file (its [loops], [devices] and
# [domains]; each service reads its own parameters from the file with
# --config /etc/haptop/$profile.toml). With the shipped host file they are
# the committed deploy/haptop@*.service.
gen=$(mktemp -d)
trap 'rm -rf "$gen"' EXIT
"$BIN_DIR/haptop" config units "$gen" --config "$conf/$profile.toml" >/dev/null
for s in $services; do
  install -m 0755 "$BIN_DIR/haptop-$s" "$DESTDIR$PREFIX/bin/haptop-$s"
  install -m 0644 "$gen/haptop@$s.service" "$units/haptop@$s.service"
done
install -m 0644 "$here/haptop.target" "$here/haptop-$profile.target" "$units/"
install -m 0644 "$here/99-haptop.rules" "$DESTDIR/etc/udev/rules.d/99-haptop.rules"
install -m 0644 "$here/README.md" "$DESTDIR$PREFIX/share/doc/haptop/README.md"
if [ -z "$DESTDIR" ]; then
  chown -R root:haptop "$conf"
  chmod 0750 "$conf/keys"
fi

if [ -z "$DESTDIR" ] && [ "${NO_SYSTEMCTL:-0}" != 1 ]; then
  udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
  systemctl daemon-reload
  systemctl enable "haptop-$profile.target"
  for s in $services; do systemctl enable "haptop@$s.service"; done
  echo "installed; start with: systemctl start haptop-$profile.target"
fi
