#!/usr/bin/env bash
# Install pickd on the cart: a virtual environment in /opt/pickd, the unit, the sysusers snippet
# and the configuration; then enable and start the service.
#
#   sudo systemd/install.sh                  # install, enable, start
#   systemd/install.sh --destdir DIR --venv-from VENV --no-start   # lay the files out under DIR (tests)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(dirname "$here")"
destdir=""
venv_from=""
start=1
while [ $# -gt 0 ]; do
    case "$1" in
        --destdir) destdir="$2"; shift 2 ;;
        --venv-from) venv_from="$2"; shift 2 ;;
        --no-start) start=0; shift ;;
        *) echo "install.sh: unknown option $1" >&2; exit 2 ;;
    esac
done
prefix="$destdir/opt/pickd"
install -d "$prefix/share" "$destdir/etc/systemd/system" "$destdir/usr/lib/sysusers.d" "$destdir/etc/pickd"
if [ -n "$venv_from" ]; then
    # Use an existing environment (a developer's checkout, the tests): a wrapper that runs its pickd.
    venv_abs="$(cd "$venv_from" && pwd)"
    install -d "$prefix/venv/bin"
    printf '#!/bin/sh\nexec %s/bin/pickd "$@"\n' "$venv_abs" > "$prefix/venv/bin/pickd"
    chmod 0755 "$prefix/venv/bin/pickd"
else
    python3 -m venv "$prefix/venv"
    "$prefix/venv/bin/pip" install --quiet "$repo"
fi
install -m 0644 "$here/pickd.service" "$destdir/etc/systemd/system/pickd.service"
install -m 0644 "$here/pickd.sysusers" "$destdir/usr/lib/sysusers.d/pickd.conf"
install -m 0644 "$repo/README.md" "$prefix/share/README.md"
if [ -n "$destdir" ]; then
    systemd-sysusers --root="$destdir" "$destdir/usr/lib/sysusers.d/pickd.conf"
else
    systemd-sysusers /usr/lib/sysusers.d/pickd.conf
fi
if [ ! -e "$destdir/etc/pickd/pickd.toml" ]; then  # never overwrite the cart's own settings
    install -m 0640 "$here/pickd.toml" "$destdir/etc/pickd/pickd.toml"
    if [ -z "$destdir" ]; then chgrp pickd /etc/pickd/pickd.toml; fi
fi
if [ -z "$destdir" ]; then
    "$prefix/venv/bin/pickd" --config /etc/pickd/pickd.toml --check-config
    systemctl daemon-reload
    if [ "$start" = 1 ]; then systemctl enable --now pickd.service; fi
fi
