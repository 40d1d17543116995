#!/usr/bin/env bash
# Installs skywatch as a systemd service (one supervised launcher).
#
#   sudo launch/systemd/install.sh [--config FILE] [--prefix /opt/skywatch]
#        [--etc /etc] [--user skywatch] [--no-enable]
#
# Copies the release binaries, the classifier model and the ONNX Runtime library
# into PREFIX, the pipeline configuration to ETC/skywatch/pipeline.toml (kept if
# it exists; default: launch/configs/demo.toml), and the unit to
# ETC/systemd/system/skywatch.service. Runs go to /var/lib/skywatch/runs, which
# systemd creates for the service user (StateDirectory=). As root with systemd
# running and without --no-enable it also creates the service user, checks the
# configuration (skywatch check) and enables and starts the unit.
# Builds what is missing first (./launch/skywatch setup).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PREFIX=/opt/skywatch
ETC=/etc
SERVICE_USER=skywatch
CONFIG="$ROOT/launch/configs/demo.toml"
ENABLE=1

while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) PREFIX="$2"; shift 2 ;;
        --etc) ETC="$2"; shift 2 ;;
        --user) SERVICE_USER="$2"; shift 2 ;;
        --config) CONFIG="$2"; shift 2 ;;
        --no-enable) ENABLE=0; shift ;;
        -h|--help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "install.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    esac
done
for p in "$PREFIX" "$ETC"; do
    case "$p" in
        /*) ;;
        *) echo "install.sh: '$p' must be an absolute path" >&2; exit 2 ;;
    esac
done
[[ "$SERVICE_USER" =~ ^[a-z_][a-z0-9_-]*$ ]] || { echo "install.sh: bad user name '$SERVICE_USER'" >&2; exit 2; }
[ -f "$CONFIG" ] || { echo "install.sh: configuration $CONFIG not found" >&2; exit 2; }

BIN="$ROOT/target/release"
ORT="$ROOT/.skywatch/onnxruntime"
if [ ! -x "$BIN/skywatch" ] || [ ! -d "$ORT" ]; then
    "$ROOT/launch/skywatch" setup
fi

log() { printf 'install.sh: %s\n' "$*" >&2; }

install -d "$PREFIX/bin" "$PREFIX/processes/classifier/model" "$PREFIX/.skywatch/onnxruntime" \
    "$ETC/skywatch" "$ETC/systemd/system"
for b in skywatch capture tracker matcher monitor classifier metrics webview mqtt bridge; do
    install -m 0755 "$BIN/$b" "$PREFIX/bin/$b"
done
install -m 0644 "$ROOT/processes/classifier/model/skywatch-cls.onnx" \
    "$ROOT/processes/classifier/model/MODEL_CARD.md" "$PREFIX/processes/classifier/model/"
cp -a "$ORT/." "$PREFIX/.skywatch/onnxruntime/"
install -m 0644 "$ROOT/README.md" "$PREFIX/README.md"
if [ -f "$ETC/skywatch/pipeline.toml" ]; then
    log "keeping the existing $ETC/skywatch/pipeline.toml"
else
    install -m 0644 "$CONFIG" "$ETC/skywatch/pipeline.toml"
fi
sed -e "s|@PREFIX@|$PREFIX|g" -e "s|@ETC@|$ETC|g" \
    -e "s|@USER@|$SERVICE_USER|g" "$ROOT/launch/systemd/skywatch.service.in" \
    > "$ETC/systemd/system/skywatch.service"
log "installed into $PREFIX, configuration $ETC/skywatch/pipeline.toml, unit $ETC/systemd/system/skywatch.service"

if [ "$ENABLE" = 1 ]; then
    if [ "$(id -u)" -ne 0 ] || [ ! -d /run/systemd/system ]; then
        log "not root or systemd not running: the unit is installed but not enabled"
        exit 0
    fi
    id -u "$SERVICE_USER" >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin "$SERVICE_USER"
    "$PREFIX/bin/skywatch" check --unreachable-ok --runs-dir /var/lib/skywatch/runs "$ETC/skywatch/pipeline.toml" \
        || { log "the configuration does not pass skywatch check (above); fix it and run systemctl start skywatch"; exit 1; }
    systemctl daemon-reload
    systemctl enable --now skywatch.service
    log "skywatch.service enabled and started (journalctl -u skywatch -f)"
fi
