#!/usr/bin/env bash
# Install the real TORCS 1.3.7 as an SCR server for the kit (`make torcs` runs this).
#
# Idempotent: every step checks whether its result is already there and says
# "done" or "skip". Two parts:
#
#   root part  (only when run as root): apt-get install of the Debian packages,
#              and a deb-src entry for bookworm main (for the robot headers).
#              A non-root user asks an administrator to run, once:
#                  sudo environment/torcs/install.sh --system
#              or installs the packages listed in PACKAGES below by hand.
#   user part  (any user, no root): fetch the source package (cached), extract
#              the robot headers, build the kit's robot and pixel hook, and lay
#              out the user-level TORCS folders in $THESIS_KIT_TORCS_HOME
#              (default: $HOME/.cache/thesis-kit/torcs).
#
# Options:  --system  only the root part      --user  only the user part
#           --force   rebuild the robot and re-lay the folders
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
KIT="${THESIS_KIT_TORCS_HOME:-$HOME/.cache/thesis-kit/torcs}"
PACKAGES=(torcs torcs-data xvfb libplib-dev g++ libgl-dev xz-utils dpkg-dev mesa-utils)
SRC_LIST=/etc/apt/sources.list.d/thesis-kit-torcs-src.sources
MODE=all
FORCE=0
for arg in "$@"; do
    case "$arg" in
        --system) MODE=system ;;
        --user) MODE=user ;;
        --force) FORCE=1 ;;
        -h|--help) sed -n '2,21p' "$0"; exit 0 ;;
        *) echo "install.sh: unknown option $arg" >&2; exit 2 ;;
    esac
done

say() { printf '  %-6s %s\n' "$1" "$2"; }
die() { echo "install.sh: $*" >&2; exit 1; }
IS_ROOT=0; [ "$(id -u)" = 0 ] && IS_ROOT=1

echo "== TORCS for the kit: kit folder $KIT"

# ----------------------------------------------------------------- root part
missing_packages() {
    local p
    for p in "${PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || echo "$p"
    done
}

has_deb_src() {
    grep -rqsE '^(deb-src|Types:.*deb-src)' /etc/apt/sources.list /etc/apt/sources.list.d/ >/dev/null
}

if [ "$MODE" != user ]; then
    MISSING="$(missing_packages | tr '\n' ' ')"
    NEED_UPDATE=0
    if ! has_deb_src; then
        if [ $IS_ROOT = 1 ]; then
            cat > "$SRC_LIST" <<'EOF'
Types: deb-src
URIs: http://deb.debian.org/debian
Suites: bookworm
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
            say done "deb-src entry for bookworm main ($SRC_LIST)"
            NEED_UPDATE=1
        else
            say need "root: a deb-src line for bookworm main (run: sudo $0 --system)"
        fi
    else
        say skip "a deb-src entry is already configured"
    fi
    # apt-get source needs the Sources index; an update is due if it is absent
    if [ $IS_ROOT = 1 ] && ! ls /var/lib/apt/lists/*_source_Sources* >/dev/null 2>&1; then
        NEED_UPDATE=1
    fi
    if [ -n "${MISSING// /}" ] || [ $NEED_UPDATE = 1 ]; then
        if [ $IS_ROOT = 1 ]; then
            echo "  ...    apt-get update"
            apt-get update -qq
        fi
    fi
    if [ -n "${MISSING// /}" ]; then
        if [ $IS_ROOT = 1 ]; then
            echo "  ...    apt-get install $MISSING(about 40 s, 520 MB of game data)"
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $MISSING >/dev/null
            say done "installed $MISSING"
        else
            die "packages missing: $MISSING; as root run: sudo $0 --system   (or: sudo apt-get install $MISSING)"
        fi
    else
        say skip "packages already installed: ${PACKAGES[*]}"
    fi
fi
[ "$MODE" = system ] && exit 0

# ----------------------------------------------------------------- user part
SYS_DATA=/usr/share/games/torcs
SYS_LIB="$(dirname "$(dpkg -L torcs 2>/dev/null | grep '/torcs-bin$' | head -1)")"
[ -x "$SYS_LIB/torcs-bin" ] || die "TORCS is not installed (no torcs-bin); as root run: $0 --system"
[ -d "$SYS_DATA/tracks" ] || die "torcs-data is not installed ($SYS_DATA/tracks missing)"
mkdir -p "$KIT"/{src,include/tmath,lib/drivers,home,data,build,logs}

# 1. the source package (394 MB, cached in $KIT/src; only the headers are extracted)
ORIG="$(ls "$KIT"/src/torcs_*.orig.tar.* 2>/dev/null | head -1 || true)"
if [ -z "$ORIG" ]; then
    echo "  ...    apt-get source --download-only torcs (394 MB, cached in $KIT/src)"
    (cd "$KIT/src" && apt-get source --download-only -qq torcs >/dev/null 2>&1) \
        || die "apt-get source torcs failed: a deb-src entry for bookworm main is needed (as root: $0 --system)"
    ORIG="$(ls "$KIT"/src/torcs_*.orig.tar.* | head -1)"
    say done "source package in $KIT/src"
else
    say skip "source package cached: $ORIG"
fi

# 2. the robot headers
if [ ! -f "$KIT/include/.complete" ]; then
    echo "  ...    extracting the robot headers from $(basename "$ORIG") (about 20 s)"
    TMP="$(mktemp -d)"
    tar -xf "$ORIG" -C "$TMP" --wildcards \
        '*/src/interfaces/*.h' '*/src/libs/tgf/tgf.h' '*/src/linux/osspec.h' \
        '*/src/libs/robottools/robottools.h' '*/src/libs/math/*.h'
    TOP="$(ls -d "$TMP"/torcs-*)"
    cp "$TOP"/src/interfaces/*.h "$TOP"/src/libs/tgf/tgf.h "$TOP"/src/linux/osspec.h \
       "$TOP"/src/libs/robottools/robottools.h "$KIT/include/"
    cp "$TOP"/src/libs/math/*.h "$KIT/include/tmath/"   # track.h includes <tmath/linalg_t.h>
    rm -rf "$TMP"
    touch "$KIT/include/.complete"
    say done "headers in $KIT/include ($(ls "$KIT"/include/*.h | wc -l) files + tmath/)"
else
    say skip "headers already in $KIT/include"
fi

# 3. the kit's robot (an SCR server) and the pixel-mode hook
CXXFLAGS=(-O2 -fPIC -shared -std=gnu++11 -D_DEFAULT_SOURCE -DSHM -I"$KIT/include" -Wall -Wno-unused-result)
ROBOT_SO="$KIT/lib/drivers/kit_scr/kit_scr.so"
HOOK_SO="$KIT/lib/kit_hook.so"
mkdir -p "$KIT/lib/drivers/kit_scr"
ROBOT_SOURCES=("$HERE"/robot/kit_scr.cpp "$HERE"/robot/kit_protocol.cpp "$HERE"/robot/kit_track.cpp "$HERE"/robot/kit_delegate.cpp)
robot_stale() {  # any robot source or header newer than the built robot
    local f
    for f in "${ROBOT_SOURCES[@]}" "$HERE"/robot/kit_*.h; do [ "$f" -nt "$ROBOT_SO" ] && return 0; done
    return 1
}
if [ $FORCE = 1 ] || [ ! -f "$ROBOT_SO" ] || robot_stale; then
    g++ "${CXXFLAGS[@]}" -o "$ROBOT_SO" "${ROBOT_SOURCES[@]}" -lGL -ldl
    say done "built $ROBOT_SO"
else
    say skip "robot up to date: $ROBOT_SO"
fi
if [ ! -f "$HERE/robot/kit_hook.cpp" ]; then
    say skip "no pixel hook source (robot/kit_hook.cpp)"
elif [ $FORCE = 1 ] || [ ! -f "$HOOK_SO" ] || [ "$HERE/robot/kit_hook.cpp" -nt "$HOOK_SO" ]; then
    g++ "${CXXFLAGS[@]}" -o "$HOOK_SO" "$HERE/robot/kit_hook.cpp" -ldl
    say done "built $HOOK_SO"
else
    say skip "pixel hook up to date: $HOOK_SO"
fi

# 4. the user-level lib folder: the system's drivers and modules, plus kit_scr
link() {  # link TARGET NAME: a symlink, replaced only when it points elsewhere
    if [ "$(readlink "$2" 2>/dev/null)" != "$1" ]; then ln -sfn "$1" "$2"; return 0; fi
    return 1
}
n=0
for d in "$SYS_LIB"/drivers/*; do link "$d" "$KIT/lib/drivers/$(basename "$d")" && n=$((n+1)); done
link "$SYS_LIB/modules" "$KIT/lib/modules" && n=$((n+1))
link "$SYS_LIB/lib" "$KIT/lib/lib" && n=$((n+1))
say "$([ $n = 0 ] && echo skip || echo done)" "lib folder $KIT/lib ($n links made)"

# 5. the user-level local folder (-l): the robot's xml and the config files
mkdir -p "$KIT/home/drivers/kit_scr" "$KIT/home/config" "$KIT/home/results"
for f in raceengine.xml style.xsl screen.xml graph.xml sound.xml; do
    [ -f "$KIT/home/config/$f" ] || cp "$SYS_DATA/config/$f" "$KIT/home/config/$f"
done
cp "$HERE/robot/kit_scr.xml" "$KIT/home/drivers/kit_scr/kit_scr.xml"
"${PYTHON:-python3}" "$HERE/configure.py" "$KIT" && say done "config: sound off, no HUD, bonnet camera ($KIT/home/config)"

# 6. the user-level data folder: the system's data, with a real tracks/road/
n=0
for e in "$SYS_DATA"/*; do
    name="$(basename "$e")"
    [ "$name" = tracks ] && continue
    link "$e" "$KIT/data/$name" && n=$((n+1))
done
mkdir -p "$KIT/data/tracks/road"
for c in "$SYS_DATA"/tracks/*; do
    [ "$(basename "$c")" = road ] && continue
    link "$c" "$KIT/data/tracks/$(basename "$c")" && n=$((n+1))
done
for t in "$SYS_DATA"/tracks/road/*; do link "$t" "$KIT/data/tracks/road/$(basename "$t")" && n=$((n+1)); done
say "$([ $n = 0 ] && echo skip || echo done)" "data folder $KIT/data ($n links made)"

# 7. the mirror-image training track (Section 5.2)
if [ ! -f "$HERE/mirror_track.py" ]; then
    say skip "no mirror script (mirror_track.py)"
elif [ $FORCE = 1 ] || [ ! -f "$KIT/data/tracks/road/g-track-1-mirror/g-track-1-mirror.acc" ]; then
    "${PYTHON:-python3}" "$HERE/mirror_track.py" --check --kit "$KIT" g-track-1 \
        && say done "mirror track g-track-1-mirror in $KIT/data/tracks/road"
else
    say skip "mirror track g-track-1-mirror already built"
fi

echo "$KIT" > "$KIT/.installed"
echo "== TORCS ready: python -m environment.torcs.launcher --help"
