#!/usr/bin/env bash
# Install alice on the robot: a venv under /opt/alice, the systemd unit, the udev rules,
# the example config and an API token. Run from a checkout, as root:
#
#   sudo deploy/install.sh              # install (or upgrade) and enable the service
#   deploy/install.sh --dry-run         # print every step instead of doing it
#
# Options:
#   --dry-run         print the commands, change nothing (no root needed)
#   --prefix DIR      where the venv goes (default /opt/alice; the unit expects the default)
#   --python PYTHON   interpreter for the venv (default python3; needs 3.11+)
#   --no-start        install and enable, but do not (re)start the service now
#
# An existing /etc/alice/alice.toml or /etc/alice/api-token is never overwritten: a newer
# example config is put next to it as alice.toml.new. See docs/OPERATIONS.md ("Install").
set -euo pipefail

PREFIX=/opt/alice
PYTHON=python3
DRY_RUN=0
START=1
SOURCE_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
ETC_DIR=/etc/alice
UNIT_DIR=/etc/systemd/system
RULES_DIR=/etc/udev/rules.d
SERVICE_USER=alice

usage() { sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; }

while [[ $# -gt 0 ]]; do
  case "$1" in
    --dry-run) DRY_RUN=1 ;;
    --prefix) PREFIX="${2:?--prefix needs a directory}"; shift ;;
    --python) PYTHON="${2:?--python needs an interpreter}"; shift ;;
    --no-start) START=0 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install.sh: unknown option '$1'; see --help" >&2; exit 2 ;;
  esac
  shift
done

# run CMD...: do it, or print it under --dry-run (shell-quoted, so it can be pasted).
run() {
  if [[ $DRY_RUN -eq 1 ]]; then
    printf '+'; printf ' %q' "$@"; printf '\n'
  else
    "$@"
  fi
}

note() { printf 'install.sh: %s\n' "$*"; }

check_prerequisites() {
  if [[ $DRY_RUN -eq 0 && $EUID -ne 0 ]]; then
    echo "install.sh: run as root (sudo deploy/install.sh), or try --dry-run first" >&2
    exit 1
  fi
  for file in pyproject.toml docs/OPERATIONS.md deploy/alice.service deploy/99-alice.rules \
    deploy/alice.toml; do
    if [[ ! -f "$SOURCE_DIR/$file" ]]; then
      echo "install.sh: $SOURCE_DIR/$file is missing; run this from an alice checkout" >&2
      exit 1
    fi
  done
  if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "install.sh: $PYTHON is missing or older than 3.11; pass --python /path/to/python3.11" >&2
    exit 1
  fi
}

create_user() {
  if id -u "$SERVICE_USER" >/dev/null 2>&1; then
    note "user $SERVICE_USER exists; making sure it is in dialout and video"
    run usermod --append --groups dialout,video "$SERVICE_USER"
  else
    run useradd --system --user-group --groups dialout,video --home-dir /var/lib/alice \
      --no-create-home --shell /usr/sbin/nologin "$SERVICE_USER"
  fi
}

install_venv() {
  run "$PYTHON" -m venv "$PREFIX/venv"
  run "$PREFIX/venv/bin/python" -m pip install --quiet --upgrade pip
  run "$PREFIX/venv/bin/python" -m pip install --quiet "$SOURCE_DIR"
}

install_docs() {
  run install -d -m 0755 "$PREFIX"
  run install -m 0644 "$SOURCE_DIR/docs/OPERATIONS.md" "$PREFIX/OPERATIONS.md"
}

install_config() {
  run install -d -m 0755 "$ETC_DIR"
  if [[ -e "$ETC_DIR/alice.toml" ]]; then
    note "$ETC_DIR/alice.toml exists; leaving it, new example at $ETC_DIR/alice.toml.new"
    run install -m 0644 "$SOURCE_DIR/deploy/alice.toml" "$ETC_DIR/alice.toml.new"
  else
    run install -m 0644 "$SOURCE_DIR/deploy/alice.toml" "$ETC_DIR/alice.toml"
  fi
  if [[ -e "$ETC_DIR/api-token" ]]; then
    note "$ETC_DIR/api-token exists; keeping it"
  elif [[ $DRY_RUN -eq 1 ]]; then
    printf '+ (umask 077; %q -c %q > %q)\n' "$PYTHON" \
      'import secrets; print(secrets.token_urlsafe(32))' "$ETC_DIR/api-token"
  else
    (umask 077; "$PYTHON" -c 'import secrets; print(secrets.token_urlsafe(32))' > "$ETC_DIR/api-token")
    note "made an API token in $ETC_DIR/api-token (root only; give it to the operator)"
  fi
}

# The unit names /opt/alice; another --prefix gets a rewritten copy.
install_unit_file() {
  local unit="$SOURCE_DIR/deploy/alice.service" dest="$UNIT_DIR/alice.service"
  if [[ "$PREFIX" == /opt/alice ]]; then
    run install -m 0644 "$unit" "$dest"
  elif [[ $DRY_RUN -eq 1 ]]; then
    printf '+ sed %q %q > %q\n' "s#/opt/alice/#$PREFIX/#g" "$unit" "$dest"
  else
    sed "s#/opt/alice/#$PREFIX/#g" "$unit" > "$dest.tmp" && chmod 0644 "$dest.tmp"
    mv "$dest.tmp" "$dest"
  fi
}

install_units() {
  install_unit_file
  run install -m 0644 "$SOURCE_DIR/deploy/99-alice.rules" "$RULES_DIR/99-alice.rules"
  if grep -q 'REPLACE_ME_' "$SOURCE_DIR/deploy/99-alice.rules"; then
    note "WARNING: 99-alice.rules still holds REPLACE_ME_ placeholders: /dev/alice-pic and"
    note "  /dev/alice-camera will not appear until you put your devices' ids in"
    note "  $RULES_DIR/99-alice.rules (see the comments at its top)"
  fi
  run systemctl daemon-reload
  run udevadm control --reload
  run udevadm trigger --subsystem-match=tty --subsystem-match=video4linux
  run systemctl enable alice.service
  if [[ $START -eq 1 ]]; then
    run systemctl restart alice.service
  fi
}

check_prerequisites
[[ $DRY_RUN -eq 1 ]] && note "dry run: nothing is changed; these are the steps"
create_user
install_venv
install_docs
install_config
install_units
note "done. Watch it:  systemctl status alice   journalctl -u alice -f"
note "Control it:      curl -H \"Authorization: Bearer \$(sudo cat $ETC_DIR/api-token)\" ..."
