#!/usr/bin/env bash
# Does a PGO profile apply to these binaries? Counts how many of the profile's Rust functions
# are defined, under the same symbol name, in the binaries (pgo/README.md, "Checking a build").
#   scripts/pgo-check.sh PROFILE BINARY...
# Exit 0: at least PGO_CHECK_MIN_PERCENT (default 20) % of them are: the binaries were built
#         like the training build, so the profile's counts reached their functions.
# Exit 1: fewer: the build did not match the profile. A Rust symbol's hash covers the crate's
#         metadata (its version, its dependencies, the compile kind: a build for the implicit
#         host is not a build for `--target <host>`), so a build unlike the training build
#         shares almost no names with it, and LLVM says nothing about that.
# Exit 2: cannot check (no llvm-profdata: `rustup component add llvm-tools`; unreadable input).
# Why 20 %: a matching fat-LTO build defines about 70 % of them (the rest were inlined
# everywhere); the `release-nolto` build of the same code defines none (2026-12-21, 0 of
# 4,526), and neither does a host-kind build of the small crate in tests/tests/pgo_profile.rs.
# Only legacy-mangled Rust names (_ZN...) are counted, which is how rustc names the workspace's
# and the registry crates' functions by default. Not counted: `main` and #[no_mangle] functions,
# and the standard library's v0 names (_R...), which come precompiled with the toolchain: they
# keep their names in any build and would make a mismatched one look partly matched (16 of
# them did, 2026-12-21). A build with -Csymbol-mangling-version=v0 is therefore not checked.
set -euo pipefail
if [ "$#" -lt 2 ]; then
  echo "usage: $0 PROFILE BINARY..." >&2
  exit 2
fi
profile=$1
shift
min_percent=${PGO_CHECK_MIN_PERCENT:-20}
tools=$(rustc --print sysroot 2>/dev/null)/lib/rustlib/$(rustc -vV 2>/dev/null | sed -n 's/^host: //p')/bin
profdata="$tools/llvm-profdata"
if [ ! -x "$profdata" ]; then
  echo "pgo-check: no llvm-profdata in $tools (rustup component add llvm-tools): not checked" >&2
  exit 2
fi
nm_tool="$tools/llvm-nm"
[ -x "$nm_tool" ] || nm_tool=nm
if [ ! -f "$profile" ]; then
  echo "pgo-check: $profile: no such file: not checked" >&2
  exit 2
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# `show --all-functions` lists each function as "  [<cgu>;]<symbol>:" (the prefix names the
# codegen unit of a function with internal linkage).
if ! "$profdata" show --all-functions "$profile" >"$work/show" 2>"$work/err"; then
  echo "pgo-check: llvm-profdata cannot read $profile: $(head -1 "$work/err"): not checked" >&2
  exit 2
fi
sed -n 's/^  \([^ ].*\):$/\1/p' "$work/show" | sed 's/^[^;]*;//' | grep '^_ZN' \
  | sort -u >"$work/profile_names" || true
for binary in "$@"; do
  if [ ! -f "$binary" ]; then
    echo "pgo-check: $binary: no such file: not checked" >&2
    exit 2
  fi
  "$nm_tool" --defined-only "$binary" 2>/dev/null | awk 'NF >= 3 { print $3 }'
done | sort -u >"$work/binary_names"

total=$(wc -l <"$work/profile_names")
if [ "$total" -eq 0 ]; then
  echo "pgo-check: $profile lists no legacy-mangled Rust functions (_ZN...): not checked" >&2
  exit 2
fi
matched=$(comm -12 "$work/profile_names" "$work/binary_names" | wc -l)
percent=$((100 * matched / total))
if [ "$percent" -ge "$min_percent" ]; then
  echo "pgo-check: profile matches: $matched of the profile's $total Rust functions ($percent %) are defined in the $# binaries" >&2
  exit 0
fi
echo "pgo-check: PROFILE DOES NOT MATCH: only $matched of the profile's $total Rust functions ($percent %, fewer than $min_percent %) are defined in the $# binaries. They were not built like the training build (another compile kind: build with --target <host> as scripts/build.sh does; or other dependency versions: remake the profile with scripts/pgo-train.sh)" >&2
exit 1
