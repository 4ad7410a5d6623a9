#!/usr/bin/env bash
# Install wavedrive as systemd services for one role. Idempotent: run it again
# after `git pull` to upgrade; a second run with nothing new changes nothing.
#
#   sudo deploy/install.sh --role vehicle|operator|router|lab [options]
#
# What it does, for the role:
#   - creates the system account `wavedrive` (vehicle: in groups dialout, video);
#   - creates a virtual environment /opt/wavedrive/venv and installs wavedrive
#     from this checkout into it (again only when the checkout changed);
#   - copies the units into /etc/systemd/system (the operator's into
#     /etc/systemd/user), replacing older versions of them (local changes
#     belong in drop-ins: `systemctl edit UNIT`);
#   - copies the example configs into /opt/wavedrive/share/config and, where
#     no config exists yet, into /etc/wavedrive/ (an existing, edited config is
#     never overwritten);
#   - runs `systemctl daemon-reload` when systemd is running, and prints the
#     `systemctl` lines that enable and start the services.
#
# Options:
#   --role ROLE             vehicle | operator | router | lab (all but the router, on one machine)
#   --user NAME             (operator, lab) also copy the operator config to NAME's ~/.config/wavedrive/
#   --prefix DIR            install into DIR as if it were / (staging, tests); no account is
#                           created and systemctl is not run
#   --dry-run               print what would change, change nothing
#   --python PY             the interpreter for the venv (default: python3; needs >= 3.11)
#   --system-site-packages  let the venv see the interpreter's packages (numpy, zenoh... already
#                           installed there), so pip fetches only what is missing; when PY is
#                           itself a venv's, that venv's packages too (Python's own option would
#                           show only its base interpreter's)
# pip's own configuration (index, proxy, PIP_* variables) decides where packages come from.
#   -h, --help              this text

set -euo pipefail

usage() { sed -n '2,/^$/{s/^# \{0,1\}//;p}' "$0"; }
die() { echo "install.sh: $*" >&2; exit 2; }

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEPLOY="$SRC/deploy"

ROLE=""
USER_NAME=""
PREFIX=""
DRY_RUN=0
PYTHON="python3"
SYSTEM_SITE=0

while [ $# -gt 0 ]; do
    case "$1" in
        --role) [ $# -ge 2 ] || die "--role needs a value"; ROLE="$2"; shift 2 ;;
        --role=*) ROLE="${1#*=}"; shift ;;
        --user) [ $# -ge 2 ] || die "--user needs a value"; USER_NAME="$2"; shift 2 ;;
        --user=*) USER_NAME="${1#*=}"; shift ;;
        --prefix) [ $# -ge 2 ] || die "--prefix needs a value"; PREFIX="$2"; shift 2 ;;
        --prefix=*) PREFIX="${1#*=}"; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        --python) [ $# -ge 2 ] || die "--python needs a value"; PYTHON="$2"; shift 2 ;;
        --python=*) PYTHON="${1#*=}"; shift ;;
        --system-site-packages) SYSTEM_SITE=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
done

case "$ROLE" in
    vehicle|operator|router|lab) ;;
    "") die "--role is required: vehicle, operator, router or lab" ;;
    *) die "--role '$ROLE': expected vehicle, operator, router or lab" ;;
esac
if [ -n "$PREFIX" ]; then
    case "$PREFIX" in /*) ;; *) PREFIX="$(pwd)/$PREFIX" ;; esac
    PREFIX="${PREFIX%/}"
fi

# The installed layout (paths as the running system sees them; PREFIX is prepended on disk).
OPT=/opt/wavedrive
VENV=$OPT/venv
SHARE=$OPT/share
ETC=/etc/wavedrive
UNITDIR=/etc/systemd/system
USERUNITDIR=/etc/systemd/user
ACCOUNT=wavedrive

# Role -> units and configs (example file -> installed name).
case "$ROLE" in
    vehicle)
        UNITS="wavedrive-vehicle.service wavedrive-vehicle-safe.service"
        USER_UNITS=""
        CONFIGS="car-vesc.toml:vehicle.toml"
        OPERATOR_CONFIG=""
        ENABLE="wavedrive-vehicle.service" ;;
    operator)
        UNITS="wavedrive-dashboard.service"
        USER_UNITS="wavedrive-operator.service"
        CONFIGS="dashboard.toml:dashboard.toml"
        OPERATOR_CONFIG="operator-g29.toml"
        ENABLE="wavedrive-dashboard.service" ;;
    router)
        UNITS="wavedrive-router.service"
        USER_UNITS=""
        CONFIGS="router.toml:router.toml"
        OPERATOR_CONFIG=""
        ENABLE="wavedrive-router.service" ;;
    lab)
        UNITS="wavedrive-vehicle.service wavedrive-vehicle-safe.service wavedrive-netem.service wavedrive-dashboard.service"
        USER_UNITS="wavedrive-operator.service"
        CONFIGS="car-sim.toml:vehicle.toml netem-paper.toml:netem.toml dashboard-lab.toml:dashboard.toml"
        OPERATOR_CONFIG="operator-lab.toml"
        ENABLE="wavedrive-vehicle.service wavedrive-netem.service wavedrive-dashboard.service" ;;
esac

CHANGED=0
say() { echo "$*"; }
# run CMD...: execute (or, with --dry-run, only show) a command that changes the system.
run() {
    CHANGED=1
    if [ "$DRY_RUN" = 1 ]; then
        echo "  would run: $*"
    else
        "$@"
    fi
}

if [ "$DRY_RUN" = 0 ] && [ -z "$PREFIX" ] && [ "$(id -u)" != 0 ]; then
    die "run as root (sudo), or use --prefix DIR / --dry-run"
fi

MODE=""
[ "$DRY_RUN" = 1 ] && MODE=", dry run"
say "wavedrive install: role $ROLE, from $SRC${PREFIX:+, into $PREFIX}$MODE"

# --- the account -------------------------------------------------------------------
if [ -n "$PREFIX" ]; then
    say "account $ACCOUNT: not created (--prefix: the staged tree has no account database)"
elif getent passwd "$ACCOUNT" >/dev/null; then
    say "account $ACCOUNT: exists"
else
    say "account $ACCOUNT: creating (system account, home /var/lib/wavedrive, no login)"
    run useradd --system --user-group --home-dir /var/lib/wavedrive --no-create-home \
        --shell /usr/sbin/nologin --comment "wavedrive services" "$ACCOUNT"
fi
if [ -z "$PREFIX" ] && { [ "$ROLE" = vehicle ] || [ "$ROLE" = lab ]; }; then
    for g in dialout video; do
        if ! getent group "$g" >/dev/null; then
            say "group $g: missing on this system (the unit's SupplementaryGroups= needs it)"
        elif id -nG "$ACCOUNT" 2>/dev/null | tr ' ' '\n' | grep -qx "$g"; then
            say "account $ACCOUNT: already in group $g"
        else
            say "account $ACCOUNT: adding to group $g"
            run usermod -a -G "$g" "$ACCOUNT"
        fi
    done
fi

# --- the virtual environment and the package ---------------------------------------
# The checkout's identity: a hash over the files that make the package.
source_hash() {
    (cd "$SRC" && find pyproject.toml common vehicle operator netem -type f \
        \( -name '*.py' -o -name '*.toml' -o -name '*.json' -o -name '*.csv' \) \
        -not -path '*/__pycache__/*' -print0 | LC_ALL=C sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)
}
HASH="$(source_hash)"
STAMP="$PREFIX$VENV/.wavedrive-source"
if [ -x "$PREFIX$VENV/bin/python" ]; then
    say "venv $VENV: exists"
else
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null \
        || die "--python $PYTHON: Python 3.11 or newer is needed"
    say "venv $VENV: creating with $PYTHON"
    VENV_ARGS=()
    if [ "$SYSTEM_SITE" = 1 ]; then
        VENV_ARGS+=(--system-site-packages)
        # The interpreter's own pip is visible through its site-packages: no second copy.
        if "$PYTHON" -c 'import pip' 2>/dev/null; then VENV_ARGS+=(--without-pip); fi
    fi
    run "$PYTHON" -m venv "${VENV_ARGS[@]}" "$PREFIX$VENV"
    if [ "$SYSTEM_SITE" = 1 ]; then
        # A venv made from a venv's interpreter sees the base interpreter's packages, not that
        # venv's: a .pth in the new venv names the latter, after the venv's own (so this
        # install's wavedrive comes first) and before the base's.
        PARENT_SITE="$("$PYTHON" -c 'import site, sys
if sys.prefix != sys.base_prefix:
    print("\n".join(p for p in site.getsitepackages() if p.startswith(sys.prefix)))')"
        if [ -n "$PARENT_SITE" ]; then
            say "venv $VENV: also sees the packages of $("$PYTHON" -c 'import sys; print(sys.prefix)')"
            if [ "$DRY_RUN" = 0 ]; then
                OWN_SITE="$("$PREFIX$VENV/bin/python" -c 'import site; print(site.getsitepackages()[0])')"
                printf '%s\n' "$PARENT_SITE" > "$OWN_SITE/wavedrive-interpreter-site.pth"
            fi
        fi
    fi
fi
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$HASH" ]; then
    say "package wavedrive: up to date with this checkout"
else
    say "package wavedrive: installing from $SRC"
    PIP_ARGS=(--disable-pip-version-check --no-input --quiet)
    # A non-editable install: the services do not depend on this checkout staying put.
    # pip (21.3 and newer) builds in the source tree, leaving build/ and wavedrive.egg-info/
    # there (root's, under sudo): it builds from a copy of the files that make the package
    # (those source_hash reads, and the README the metadata names), so the checkout is never
    # written to.
    BUILD_SRC="$(mktemp -d)"
    trap 'rm -rf "$BUILD_SRC"' EXIT
    (cd "$SRC" && cp -R pyproject.toml README.md common vehicle operator netem "$BUILD_SRC"/)
    find "$BUILD_SRC" -name __pycache__ -prune -exec rm -rf {} +
    run "$PREFIX$VENV/bin/python" -m pip install "${PIP_ARGS[@]}" "$BUILD_SRC"
    if [ "$DRY_RUN" = 0 ]; then echo "$HASH" > "$STAMP"; fi
fi

# --- files -------------------------------------------------------------------------
# put SRC DEST MODE: install SRC at DEST, replacing a different older copy.
put() {
    local src="$1" dest="$PREFIX$2" mode="$3"
    if [ -f "$dest" ] && cmp -s "$src" "$dest"; then
        say "unchanged: $2"
        return
    fi
    if [ -f "$dest" ]; then say "updating:  $2"; else say "installing: $2"; fi
    run install -D -m "$mode" "$src" "$dest"
}
# put_config SRC DEST [OWNER]: install SRC at DEST only if DEST does not exist yet.
put_config() {
    local src="$1" dest="$PREFIX$2" owner="${3:-}"
    if [ -e "$dest" ]; then
        if cmp -s "$src" "$dest"; then
            say "unchanged: $2"
        else
            say "kept (edited): $2 (the new example is in $SHARE/config/$(basename "$src"))"
        fi
        return
    fi
    say "installing: $2 (from $(basename "$src"))"
    run install -D -m 0640 "$src" "$dest"
    if [ -n "$owner" ] && [ -z "$PREFIX" ]; then run chown "$owner" "$dest"; fi
}

put "$SRC/README.md" "$SHARE/README.md" 0644
put "$DEPLOY/README.md" "$SHARE/deploy-README.md" 0644
for f in "$DEPLOY"/config/*.toml; do
    put "$f" "$SHARE/config/$(basename "$f")" 0644
done
for u in "$DEPLOY"/systemd/*.service; do
    put "$u" "$SHARE/systemd/$(basename "$u")" 0644
done
for u in $UNITS; do
    put "$DEPLOY/systemd/$u" "$UNITDIR/$u" 0644
done
for u in $USER_UNITS; do
    put "$DEPLOY/systemd/$u" "$USERUNITDIR/$u" 0644
done
# /etc/wavedrive: root-owned, readable by the services' group only (configs may name key files).
if [ ! -d "$PREFIX$ETC" ]; then
    say "creating: $ETC"
    run install -d -m 0750 "$PREFIX$ETC"
    if [ -z "$PREFIX" ]; then run chgrp "$ACCOUNT" "$ETC"; fi
fi
for pair in $CONFIGS; do
    put_config "$DEPLOY/config/${pair%%:*}" "$ETC/${pair##*:}" "root:$ACCOUNT"
done
if [ -n "$OPERATOR_CONFIG" ]; then
    if [ -n "$USER_NAME" ]; then
        if [ -n "$PREFIX" ]; then
            HOME_DIR="/home/$USER_NAME"
        else
            HOME_DIR="$(getent passwd "$USER_NAME" | cut -d: -f6)"
            [ -n "$HOME_DIR" ] || die "--user $USER_NAME: no such user"
        fi
        # The directories belong to the operator (calibration rewrites the file there).
        for d in "$HOME_DIR/.config" "$HOME_DIR/.config/wavedrive"; do
            if [ ! -d "$PREFIX$d" ]; then
                say "creating: $d"
                if [ -n "$PREFIX" ]; then run install -d -m 0755 "$PREFIX$d"
                else run install -d -m 0755 -o "$USER_NAME" -g "$(id -gn "$USER_NAME")" "$d"; fi
            fi
        done
        put_config "$DEPLOY/config/$OPERATOR_CONFIG" "$HOME_DIR/.config/wavedrive/operator.toml" "$USER_NAME:"
    else
        say "operator config: not copied (no --user); each operator runs:"
        say "  install -D -m 0600 $SHARE/config/$OPERATOR_CONFIG ~/.config/wavedrive/operator.toml"
    fi
fi

# --- systemd -------------------------------------------------------------------------
if [ -n "$PREFIX" ]; then
    say "systemd: not reloaded (--prefix)"
elif [ -d /run/systemd/system ]; then
    run systemctl daemon-reload
else
    say "systemd: not running on this machine; units installed, nothing reloaded"
fi

echo
if [ "$DRY_RUN" = 1 ]; then
    if [ "$CHANGED" = 1 ]; then echo "dry run: the changes above were not made"; else echo "dry run: nothing to change"; fi
elif [ "$CHANGED" = 0 ]; then
    echo "nothing changed"
fi
echo "Review the configs in $ETC/ first (vehicle_id, router address, serial port). Then:"
for u in $ENABLE; do
    echo "  sudo systemctl enable --now $u"
done
if [ -n "$USER_UNITS" ]; then
    echo "and, as each operator, in the desktop session:"
    echo "  systemctl --user daemon-reload"
    echo "  systemctl --user start wavedrive-operator.service    # or: enable, to start with the session"
fi
echo "Logs: journalctl -u UNIT -f (user unit: journalctl --user -u wavedrive-operator -f)"
