# Shared by the model fetch scripts (scripts/fetch-*.sh), which source it: a model file kept in
# a cache directory, checked against its SHA-256, fetched only once.
#
#   fetch_model TOOL NAME SHA256 EXTRACT
#
# prints the path of NAME in ${COLMIN_MODELS:-$HOME/.cache/colmin/models} once the file there
# has the SHA-256; otherwise it runs `EXTRACT TMPDIR OUT` (a function of the calling script
# that downloads into TMPDIR and writes the file to OUT), checks OUT and moves it into the
# cache. A file with another SHA-256 is an error that names TOOL.

_fetch_tmp=""
_fetch_cleanup() { [ -n "$_fetch_tmp" ] && rm -rf "$_fetch_tmp"; }

sha256_is() { [ -f "$1" ] && [ "$(sha256sum "$1" | cut -d' ' -f1)" = "$2" ]; }

fetch_model() {
  local tool="$1" name="$2" sha="$3" extract="$4"
  local dir="${COLMIN_MODELS:-$HOME/.cache/colmin/models}"
  local target="$dir/$name"
  if sha256_is "$target" "$sha"; then
    echo "$target"
    return 0
  fi
  mkdir -p "$dir"
  _fetch_tmp="$(mktemp -d)"
  trap _fetch_cleanup EXIT
  "$extract" "$_fetch_tmp" "$_fetch_tmp/$name"
  if ! sha256_is "$_fetch_tmp/$name" "$sha"; then
    echo "$tool: $name does not have the expected SHA-256 $sha" >&2
    return 1
  fi
  mv "$_fetch_tmp/$name" "$target"
  echo "$target"
}
