#!/usr/bin/env bash
# Builds the `ipopt` executable (Ipopt's AMPL driver, which Pyomo's SolverFactory('ipopt') runs)
# from Debian's own packages and installs it into DEST (default: .venv/bin under the project root).
#
# Debian 12 ships the Ipopt library (coinor-libipopt1v5) and the AMPL solver library
# (libamplsolver-dev) but no `ipopt` executable. The driver is two small C++ files in Debian's
# coinor-ipopt source package, so we fetch that source with `apt-get source` and compile just
# those files against the installed libraries. coinor-libipopt-dev is deliberately not used: it
# pulls in dozens of packages including MPI.
#
# Usage: scripts/install_ipopt.sh [DEST]   (a relative DEST is taken from the current directory)
# Idempotent: exits at once when DEST/ipopt already exists and runs.
set -euo pipefail

log() { echo "install_ipopt: $*"; }
fail() { echo "install_ipopt: FAILED: $*" >&2; exit 1; }

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
dest=${1:-$root/.venv/bin}
target=$dest/ipopt

# `ipopt -v` prints the version and exits 0 without reading a problem.
if [ -x "$target" ] && "$target" -v >/dev/null 2>&1; then
  log "$target already works: $("$target" -v 2>/dev/null | head -n1)"
  exit 0
fi

# Fail before any work when the destination cannot be made.
mkdir -p "$dest" 2>/dev/null || fail "cannot create $dest"

work=$(mktemp -d "${TMPDIR:-/tmp}/install_ipopt.XXXXXX")
trap 'rm -rf "$work"' EXIT
# As root apt downloads as the unprivileged _apt user, which must be able to reach these dirs.
chmod 755 "$work"

sudo_if_needed() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

# Runtime libraries, the ASL headers, a compiler, and dpkg-source (from dpkg-dev) to unpack.
apt_packages=(coinor-libipopt1v5 libamplsolver-dev g++ dpkg-dev)
missing=()
for pkg in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  log "installing apt packages: ${missing[*]}"
  sudo_if_needed apt-get update -qq >"$work/apt.log" 2>&1 \
    || { cat "$work/apt.log" >&2; fail "apt-get update"; }
  sudo_if_needed env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" >"$work/apt.log" 2>&1 \
    || { cat "$work/apt.log" >&2; fail "apt-get install ${missing[*]}"; }
fi

# Build against the source of exactly the library version that is installed, so the headers match.
read -r src_pkg src_ver < <(dpkg-query -W -f='${source:Package} ${source:Version}\n' coinor-libipopt1v5) \
  || fail "cannot read the source package of coinor-libipopt1v5"
libipopt=$(dpkg-query -L coinor-libipopt1v5 | grep -E '/libipopt\.so\.[0-9]+$' | head -n1) || true
[ -n "$libipopt" ] && [ -e "$libipopt" ] || fail "libipopt.so.N not found in coinor-libipopt1v5"
asl_inc=$(dpkg-query -L libamplsolver-dev | grep -E '/asl\.h$' | head -n1) || true
[ -n "$asl_inc" ] || fail "asl.h not found in libamplsolver-dev"
asl_inc=$(dirname "$asl_inc")

# A private deb-src list made from the system's own sources, with private lists and cache, so the
# system's apt configuration and state stay untouched.
mkdir -p "$work/apt/lists/partial" "$work/apt/cache/archives/partial" "$work/apt/sources.list.d" "$work/src"
shopt -s nullglob
for f in /etc/apt/sources.list.d/*.sources; do
  sed -E 's/^Types:.*/Types: deb-src/' "$f" >"$work/apt/sources.list.d/$(basename "$f")"
done
for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
  [ -f "$f" ] || continue
  sed -nE 's/^[[:space:]]*deb[[:space:]]+/deb-src /p' "$f" >>"$work/apt/sources.list"
done
shopt -u nullglob
touch "$work/apt/sources.list"
apt_opts=(
  -o "Dir::State::Lists=$work/apt/lists"
  -o "Dir::Cache=$work/apt/cache"
  -o "Dir::Etc::sourcelist=$work/apt/sources.list"
  -o "Dir::Etc::sourceparts=$work/apt/sources.list.d"
)
if [ "$(id -u)" = 0 ] && id _apt >/dev/null 2>&1; then
  chown _apt "$work/src"
fi

log "fetching $src_pkg $src_ver source"
# An error from some other repository's deb-src index need not matter; apt-get source decides.
apt-get "${apt_opts[@]}" -qq update >"$work/update.log" 2>&1 || true
(cd "$work/src" && apt-get "${apt_opts[@]}" -qq source "$src_pkg=$src_ver") >"$work/source.log" 2>&1 \
  || { cat "$work/update.log" "$work/source.log" >&2; fail "apt-get source $src_pkg=$src_ver"; }
srcdir=$(find "$work/src" -mindepth 1 -maxdepth 1 -type d | head -n1)
ip=$srcdir/Ipopt/src
[ -f "$ip/Apps/AmplSolver/ampl_ipopt.cpp" ] || fail "ampl_ipopt.cpp not found in $src_pkg source"

# IpoptConfig.h is normally in the tree (without HAVE_CONFIG_H it reads config_ipopt_default.h);
# if either is absent, provide the few public macros the driver needs.
mkdir -p "$work/gen"
if [ ! -f "$ip/Common/IpoptConfig.h" ] || [ ! -f "$ip/Common/config_ipopt_default.h" ]; then
  ver=${src_ver%%-*}; ver=${ver#*:}
  IFS=. read -r vmaj vmin vrel <<<"$ver"
  cat >"$work/gen/IpoptConfig.h" <<EOF
#ifndef __IPOPTCONFIG_H__
#define __IPOPTCONFIG_H__
#define IPOPT_VERSION "$ver"
#define IPOPT_VERSION_MAJOR ${vmaj:-0}
#define IPOPT_VERSION_MINOR ${vmin:-0}
#define IPOPT_VERSION_RELEASE ${vrel:-0}
#define IPOPTLIB_EXPORT
#define IPOPTAMPLINTERFACELIB_EXPORT
#ifndef FORTRAN_INTEGER_TYPE
#define FORTRAN_INTEGER_TYPE int
#endif
#endif
EOF
fi

log "compiling the AMPL driver"
incs=(-I"$work/gen" -I"$asl_inc")
for d in Common LinAlg LinAlg/TMatrices Interfaces Algorithm Apps/AmplSolver; do incs+=(-I"$ip/$d"); done
# What configure would otherwise detect: the C++ headers in use and Fortran's INTEGER as int.
defs=(-DFORTRAN_INTEGER_TYPE=int)
for h in CSTDDEF CSTRING CSTDIO CSTDLIB CMATH CASSERT CCTYPE CFLOAT CSTDARG CTIME; do defs+=("-DHAVE_$h"); done
g++ -O2 "${defs[@]}" "${incs[@]}" -o "$work/ipopt" \
  "$ip/Apps/AmplSolver/ampl_ipopt.cpp" "$ip/Apps/AmplSolver/AmplTNLP.cpp" \
  "$libipopt" -lamplsolver -ldl >"$work/gcc.log" 2>&1 \
  || { tail -n 30 "$work/gcc.log" >&2; fail "compiling ampl_ipopt.cpp/AmplTNLP.cpp"; }
"$work/ipopt" -v >/dev/null 2>&1 || fail "the built ipopt does not run"

install -m 755 "$work/ipopt" "$target" || fail "cannot install into $dest"
log "installed $target: $("$target" -v 2>/dev/null | head -n1)"
