#!/usr/bin/env bash
# Builds the Debian roots that hold real Blender binaries, in a cache folder outside the repository:
#
#   tools/blender_roots.sh trixie   Debian trixie with Blender 4.3.2 (system Python 3.13)
#   tools/blender_roots.sh sid      Debian sid with Blender 5.2.2 LTS (system Python 3.14)
#   tools/blender_roots.sh bpy52    the bpy 5.2 module in a venv inside the trixie root (/opt/bpy52)
#
# Both roots also hold Xvfb, xdotool, xwd and netpbm for the window tests. Each step leaves a stamp
# named for what it installed, so a second run returns at once, and takes a lock, so two makes
# running at once wait for each other instead of building the same root twice. A half-built root
# (debootstrap not finished) is removed and built again; a changed package list installs only
# what is new. Every mount needed while building lives in a private mount
# namespace (unshare --mount), so nothing stays mounted when a step ends or fails.
set -euo pipefail

CACHE=${TWIST_REFINER_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/twist_refiner}
ROOTS=$CACHE/roots
BPY_VERSION=5.2.4
WINDOW_PACKAGES="xvfb x11-apps x11-utils netpbm xdotool"
# procps: the tests look for leftover worker processes with ps.
TEST_PACKAGES="procps $WINDOW_PACKAGES"
# sid's Blender 5.2.2 imports cattrs, requests and zstandard in its extension code at every start.
declare -A PACKAGES=(
    [trixie]="blender python3-numpy python3-venv $TEST_PACKAGES"
    [sid]="blender python3-numpy python3-cattr python3-requests python3-zstandard $TEST_PACKAGES"
)
# The archive's sid Release file is past its Valid-Until date; it is still the archive's own.
APT_OPTIONS=(-o Acquire::Check-Valid-Until=false -o APT::Install-Recommends=false -o Dpkg::Use-Pty=0 -q)

log() { echo "[blender_roots $(date -u +%H:%M:%S)] $*" >&2; }

# in_root ROOT COMMAND...: run COMMAND chrooted in ROOT with /proc and /dev mounted, in a private
# mount namespace (the mounts disappear with the process).
in_root() {
    local root=$1
    shift
    unshare --mount --propagation private -- /bin/sh -c '
        root=$1; shift
        mount -t proc proc "$root/proc" && mount --rbind /dev "$root/dev" && mount --rbind /sys "$root/sys" &&
        exec chroot "$root" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8 \
            DEBIAN_FRONTEND=noninteractive "$@"' sh "$root" "$@"
}

# remove_partial DIR: delete a half-built root, refusing if anything is mounted inside it.
remove_partial() {
    local dir=$1
    [ -e "$dir" ] || return 0
    if findmnt -rno TARGET | grep -q "^$dir\(/\|$\)"; then
        log "refusing to remove $dir: something is mounted inside it"
        exit 1
    fi
    log "removing the half-built $dir"
    rm -rf --one-file-system "$dir"
}

ensure_debootstrap() {
    command -v debootstrap >/dev/null 2>&1 && return 0
    log "installing debootstrap on the host"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap
}

# stamp_for SUITE: the stamp's name carries a digest of the package list, so a changed list rebuilds.
stamp_for() {
    local digest
    digest=$(echo "$1 ${PACKAGES[$1]}" | sha256sum | cut -c1-12)
    echo "$ROOTS/.$1.stamp-$digest"
}

# debootstrap_suite SUITE ROOT: the bare system, once; its own stamp, so a changed package list
# only installs what is new.
debootstrap_suite() {
    local suite=$1 root=$2
    [ -e "$ROOTS/.$suite.debootstrapped" ] && return 0
    ensure_debootstrap
    remove_partial "$root"
    log "debootstrap $suite into $root"
    unshare --mount --propagation private -- \
        debootstrap --variant=minbase --include=ca-certificates "$suite" "$root" >"$ROOTS/.$suite.debootstrap.log" 2>&1 ||
        { tail -20 "$ROOTS/.$suite.debootstrap.log" >&2; exit 1; }
    cp /etc/resolv.conf "$root/etc/resolv.conf"
    touch "$ROOTS/.$suite.debootstrapped"
}

build_suite() {
    local suite=$1 root=$ROOTS/$1 stamp
    stamp=$(stamp_for "$suite")
    [ -e "$stamp" ] && return 0
    local start=$SECONDS
    rm -f "$ROOTS/.$suite.stamp-"*
    debootstrap_suite "$suite" "$root"
    log "installing ${PACKAGES[$suite]} in $suite"
    in_root "$root" apt-get "${APT_OPTIONS[@]}" update >"$ROOTS/.$suite.apt.log" 2>&1
    # shellcheck disable=SC2086  # the package list is split on purpose
    in_root "$root" apt-get "${APT_OPTIONS[@]}" install -y ${PACKAGES[$suite]} >>"$ROOTS/.$suite.apt.log" 2>&1 ||
        { tail -20 "$ROOTS/.$suite.apt.log" >&2; exit 1; }
    in_root "$root" apt-get clean
    in_root "$root" blender --version | grep "^Blender" >&2
    touch "$stamp"
    log "$suite ready in $((SECONDS - start)) s"
}

# The bpy 5.2 wheel needs Python 3.13: trixie's. The wheels are fetched on the host (the root has no
# pip) and installed in the root from files.
build_bpy52() {
    local root=$ROOTS/trixie wheels=$CACHE/wheels/bpy-$BPY_VERSION-cp313
    local stamp=$ROOTS/.bpy52.stamp-$BPY_VERSION host_python=${PYTHON:-python3}
    [ -e "$stamp" ] && return 0
    build_suite trixie
    local start=$SECONDS
    log "downloading bpy $BPY_VERSION wheels for Python 3.13 into $wheels"
    mkdir -p "$wheels"
    "$host_python" -m pip download --quiet --disable-pip-version-check -d "$wheels" \
        --python-version 3.13 --only-binary=:all: --platform manylinux_2_28_x86_64 \
        --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform any \
        "bpy==$BPY_VERSION" pytest hypothesis
    rm -rf --one-file-system "$root/opt/bpy52" "$root/opt/wheels"
    mkdir -p "$root/opt/wheels"
    log "installing bpy $BPY_VERSION into $root/opt/bpy52"
    unshare --mount --propagation private -- /bin/sh -c '
        mount --bind "$1" "$2/opt/wheels" && exec chroot "$2" /usr/bin/env -i PATH=/usr/bin:/bin HOME=/root \
            /bin/sh -c "python3.13 -m venv /opt/bpy52 && /opt/bpy52/bin/pip install --quiet --no-index \
                --disable-pip-version-check --find-links /opt/wheels bpy==$3 pytest hypothesis"' \
        sh "$wheels" "$root" "$BPY_VERSION"
    rmdir "$root/opt/wheels"
    touch "$stamp"
    log "bpy52 ready in $((SECONDS - start)) s"
}

[ $# -gt 0 ] || { echo "usage: $0 trixie|sid|bpy52..." >&2; exit 2; }
[ "$(id -u)" -eq 0 ] || { echo "$0: building Debian roots needs root (debootstrap, chroot)" >&2; exit 1; }
mkdir -p "$ROOTS"
for target in "$@"; do
    case $target in
        trixie | sid | bpy52) ;;
        *) echo "$0: unknown root '$target' (trixie, sid or bpy52)" >&2; exit 2 ;;
    esac
    # One lock per root: trixie and bpy52 share the trixie root, so they share its lock.
    lock_name=${target/bpy52/trixie}
    exec 9>"$ROOTS/.$lock_name.lock"
    flock 9
    if [ "$target" = bpy52 ]; then build_bpy52; else build_suite "$target"; fi
    exec 9>&-
done
