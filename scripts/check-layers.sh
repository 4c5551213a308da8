#!/usr/bin/env bash
# The layer check: every #include "X/..." in a component folder's .cc/.h files must name the
# folder itself or a folder on its line of cmake/layers.txt (the table CMake checks the
# walkgen:: links against at configure time). Exits 1 naming each offending file, include
# and the missing dependency. The include views (cmake/WalkgenComponent.cmake) make such an
# include fail to compile anyway; this gives the readable message, and runs in a second.
#
# Usage: scripts/check-layers.sh [SOURCE_ROOT]   (default: the repository of this script)
set -euo pipefail
root="${1:-$(cd "$(dirname "$0")/.." && pwd)}"
table="$root/cmake/layers.txt"
[[ -r "$table" ]] || { echo "check-layers: cannot read $table" >&2; exit 2; }

declare -A deps=()  # folder -> " dep dep " ; folder/file -> " extra "
while IFS= read -r line; do
  line="${line%%#*}"
  [[ "$line" =~ ^[[:space:]]*([^:[:space:]]+)[[:space:]]*:(.*)$ ]] || continue
  deps["${BASH_REMATCH[1]}"]=" $(echo ${BASH_REMATCH[2]}) "
done <"$table"

failures=0
fail() { echo "check-layers: $*" >&2; failures=$((failures + 1)); }

# Every component folder (a top-level folder with a CMakeLists.txt, tests/ aside) has a line.
for cml in "$root"/*/CMakeLists.txt; do
  folder="$(basename "$(dirname "$cml")")"
  [[ "$folder" == tests || "$folder" == build* ]] && continue
  [[ -v "deps[$folder]" ]] || fail "$folder/ has a CMakeLists.txt but no line in cmake/layers.txt"
done

for folder in "${!deps[@]}"; do
  [[ "$folder" == */* || ! -d "$root/$folder" ]] && continue
  while IFS= read -r file; do
    rel="${file#"$root"/}"
    # #include "X/..." lines, as "X/rest".
    while IFS= read -r inc; do
      x="${inc%%/*}"
      [[ "$x" == walkgen ]] && x=proto  # generated walkgen/v1/*.pb.h
      # Only folders of this repository count; "absl/...", "spdlog/..." are external.
      [[ "$x" == proto || -d "$root/$x" ]] || continue
      [[ "$x" == "$folder" ]] && continue
      [[ "${deps[$folder]}" == *" $x "* ]] && continue
      [[ -v "deps[$rel]" && "${deps[$rel]}" == *" $x "* ]] && continue
      fail "$rel: #include \"$inc\": $folder/ does not depend on $x/" \
           "(add $x to '$folder:' in cmake/layers.txt and link its target in $folder/CMakeLists.txt," \
           "or include something $folder/ may use)"
    done < <(sed -n 's/^[[:space:]]*#[[:space:]]*include[[:space:]]*"\([^"]*\/[^"]*\)".*/\1/p' "$file")
  done < <(find "$root/$folder" -type f \( -name '*.cc' -o -name '*.h' \) | sort)
done

if ((failures > 0)); then
  echo "check-layers: $failures problem(s); the table is cmake/layers.txt" >&2
  exit 1
fi
echo "check-layers: every include is within its folder's layers (cmake/layers.txt)"
