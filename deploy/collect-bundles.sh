#!/usr/bin/env bash
# Copy every model bundle (a directory holding manifest.json) found below SRC into DEST, keeping
# its path below SRC, and write CONFIG: the server's model config, {"models": {NAME: DIR}}, naming
# each bundle by its folder name (which must be unique) at its location below PREFIX, where the
# image puts DEST.
# Used by deploy/Dockerfile; runs anywhere with bash and find.
#
#   deploy/collect-bundles.sh SRC DEST CONFIG PREFIX
#   e.g. deploy/collect-bundles.sh models /out/opt/offdyn/models /out/etc/offdyn/models.json /opt/offdyn/models
set -euo pipefail
if (($# != 4)); then
  echo "usage: $0 SRC DEST CONFIG PREFIX" >&2
  exit 2
fi
src="${1%/}" dest="${2%/}" config="$3" prefix="${4%/}"
[[ -d "$src" ]] || { echo "collect-bundles: $src is not a directory" >&2; exit 1; }
mkdir -p "$dest" "$(dirname "$config")"

entries=()
declare -A seen=()
while IFS= read -r manifest; do
  dir="$(dirname "$manifest")"
  rel="${dir#"$src"}"
  rel="${rel#/}"
  [[ -n "$rel" ]] || rel="$(basename "$dir")"
  case "$rel" in
    *[!A-Za-z0-9._/-]*)
      echo "collect-bundles: bundle path '$rel' has characters outside [A-Za-z0-9._/-]" >&2
      exit 1
      ;;
  esac
  name="$(basename "$rel")"
  if [[ -n "${seen[$name]:-}" ]]; then
    echo "collect-bundles: two bundles are named '$name': ${seen[$name]} and $dir" >&2
    exit 1
  fi
  seen[$name]="$dir"
  mkdir -p "$dest/$rel"
  cp -a "$dir/." "$dest/$rel/"
  entries+=("    \"$name\": \"$prefix/$rel\"")
done < <(find "$src" -name manifest.json -not -path '*/target/*' -not -path '*/src/*' | LC_ALL=C sort)

{
  echo '{'
  if ((${#entries[@]})); then
    echo '  "models": {'
    last=$((${#entries[@]} - 1))
    for i in "${!entries[@]}"; do
      if ((i < last)); then echo "${entries[$i]},"; else echo "${entries[$i]}"; fi
    done
    echo '  }'
  else
    echo '  "models": {}'
  fi
  echo '}'
} >"$config.partial"
mv "$config.partial" "$config"
echo "collect-bundles: ${#entries[@]} model bundle(s) from $src" >&2
