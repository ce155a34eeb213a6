#!/usr/bin/env bash
# Install Mesa's software Vulkan driver (lavapipe) into the project, for SAPIEN / ManiSkill3 on machines without a
# GPU. SAPIEN needs a Vulkan device to render and to build any visual shape, so ManiSkill's stock scenes need one
# even for state observations. The lavapipe of Debian bookworm (Mesa 22.3, Vulkan 1.1) is refused by SAPIEN
# ("Failed to find a supported physical device"); the one in bookworm-backports (Mesa 25.0) works.
#
# Nothing is installed system-wide and nothing under /etc is written: apt runs with private sources, lists and
# cache (the mirror is the one the system's own apt sources name), `apt-get download` fetches the .deb files that
# the system lacks or has too old (apt's own resolution against the installed packages decides which), and
# `dpkg -x` unpacks them under .lavapipe/. The result:
#
#   .lavapipe/root/            the unpacked packages (only the lavapipe ICD is kept)
#   .lavapipe/lvp_icd.json     the ICD manifest, library_path pointing at the unpacked libvulkan_lvp.so
#   .lavapipe/env.sh           `. .lavapipe/env.sh` exports VK_ICD_FILENAMES, VK_DRIVER_FILES, LD_LIBRARY_PATH
#   .lavapipe/env.json         the same facts for Python (more_plugins.maniskill_tasks.vulkan)
#   .lavapipe/installed        stamp: the packages and versions unpacked
#
# Idempotent: when the stamp and the files are there it exits at once. Options: --force (reinstall), --check
# (exit 1 unless installed; does nothing else). Environment: LAVAPIPE_DIR (default <repo>/.lavapipe; a relative
# path is taken from the repository root).
set -euo pipefail
cd "$(dirname "$0")/.."
DEST=$(realpath -m "${LAVAPIPE_DIR:-$PWD/.lavapipe}")
STAMP_FORMAT="lavapipe-install/1"
FORCE=0
CHECK=0
for arg in "$@"; do
  case "$arg" in
    --force) FORCE=1 ;;
    --check) CHECK=1 ;;
    *) echo "usage: $0 [--force|--check]" >&2; exit 2 ;;
  esac
done

installed() {
  [ -f "$DEST/installed" ] && [ "$(head -n1 "$DEST/installed")" = "$STAMP_FORMAT" ] \
    && [ -f "$DEST/env.sh" ] && [ -f "$DEST/env.json" ] && [ -f "$DEST/lvp_icd.json" ] \
    && [ -f "$(sed -n 's/.*"library_path": *"\([^"]*\)".*/\1/p' "$DEST/lvp_icd.json")" ]
}

if [ "$CHECK" = 1 ]; then
  if installed; then echo "lavapipe: installed in $DEST"; exit 0; fi
  echo "lavapipe: not installed (run bash scripts/setup_lavapipe.sh)" >&2; exit 1
fi
if [ "$FORCE" = 0 ] && installed; then
  echo "lavapipe: already installed in $DEST"
  exit 0
fi

for tool in apt-get dpkg ldd awk sed; do
  command -v "$tool" >/dev/null || { echo "lavapipe: '$tool' is missing (a Debian system is needed)" >&2; exit 1; }
done

# ------------------------------------------------------------------------------------------ the system's mirror
. /etc/os-release
CODENAME=${VERSION_CODENAME:-bookworm}
if [ "${ID:-}" != debian ]; then
  echo "lavapipe: this script expects Debian (found ID=${ID:-unknown}); install mesa-vulkan-drivers >= 24.3 yourself" >&2
  exit 1
fi

# Prints "URI<TAB>SIGNED_BY" of the first enabled 'deb' source that serves suite $CODENAME, from the deb822
# *.sources files and from the one-line sources.list format.
find_mirror() {
  local f hit
  for f in /etc/apt/sources.list.d/*.sources; do
    [ -f "$f" ] || continue
    hit=$(awk -v want="$CODENAME" '
      function flush() {
        if (types ~ /(^| )deb( |$)/ && enabled != "no" && (" " suites " ") ~ (" " want " ") && uris != "") {
          split(uris, u, " "); print u[1] "\t" signed; found = 1; exit
        }
        types = ""; suites = ""; uris = ""; signed = ""; enabled = ""
      }
      /^[ \t]*#/ { next }
      /^[ \t]*$/ { flush(); next }
      {
        key = tolower($1); sub(/:$/, "", key); val = $0; sub(/^[^:]*:[ \t]*/, "", val)
        if (key == "types") types = val
        else if (key == "suites") suites = val
        else if (key == "uris") uris = val
        else if (key == "signed-by") signed = val
        else if (key == "enabled") enabled = tolower(val)
      }
      END { if (!found) flush() }
    ' "$f")
    if [ -n "$hit" ]; then printf '%s\n' "$hit"; return 0; fi
  done
  for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
    [ -f "$f" ] || continue
    hit=$(awk -v want="$CODENAME" '
      $1 != "deb" { next }
      {
        signed = ""; i = 2
        if ($2 ~ /^\[/) {
          while (i <= NF) {
            if ($i ~ /signed-by=/) { s = $i; sub(/.*signed-by=/, "", s); sub(/\]$/, "", s); signed = s }
            if ($i ~ /\]$/) { i++; break }
            i++
          }
        }
        if ($(i + 1) == want) { print $i "\t" signed; exit }
      }
    ' "$f")
    if [ -n "$hit" ]; then printf '%s\n' "$hit"; return 0; fi
  done
}

MIRROR_LINE=$(find_mirror || true)
MIRROR=$(printf '%s' "$MIRROR_LINE" | cut -f1)
SIGNED_BY=$(printf '%s' "$MIRROR_LINE" | cut -f2)
if [ -z "$MIRROR" ]; then
  echo "lavapipe: no apt source for suite '$CODENAME' found under /etc/apt" >&2
  exit 1
fi
[ -n "$SIGNED_BY" ] || SIGNED_BY=/usr/share/keyrings/debian-archive-keyring.gpg
echo "lavapipe: mirror $MIRROR, suites $CODENAME and $CODENAME-backports"

# ------------------------------------------------------------------------------------------ private apt
WORK="$DEST.tmp"
rm -rf "$WORK"
mkdir -p "$WORK/apt/lists/partial" "$WORK/apt/cache/archives/partial" "$WORK/apt/sources.list.d" "$WORK/debs" \
  "$WORK/root"
cat > "$WORK/apt/sources.list" <<EOF
deb [signed-by=$SIGNED_BY] $MIRROR $CODENAME main
deb [signed-by=$SIGNED_BY] $MIRROR $CODENAME-backports main
EOF
APT_OPTS=(
  -o "Dir::Etc::SourceList=$WORK/apt/sources.list"
  -o "Dir::Etc::SourceParts=$WORK/apt/sources.list.d"
  -o "Dir::State::Lists=$WORK/apt/lists"
  -o "Dir::Cache=$WORK/apt/cache"
  -o "Dir::Cache::pkgcache=" -o "Dir::Cache::srcpkgcache="
  -o "APT::Sandbox::User=$(id -un)"
  -o "Debug::NoLocking=1"
  -o "APT::Get::List-Cleanup=0"
)
apt-get "${APT_OPTS[@]}" -qq update

# apt's own resolution against the installed packages: what must be added or upgraded for the driver
SIM=$(apt-get "${APT_OPTS[@]}" -s --no-install-recommends install "mesa-vulkan-drivers/$CODENAME-backports")
mapfile -t PKGS < <(printf '%s\n' "$SIM" | awk '$1 == "Inst" {
  v = $0; sub(/^[^(]*\(/, "", v); sub(/ .*/, "", v); print $2 "=" v }')
# the driver itself even when the system has it installed already (then its libraries are there too)
if ! printf '%s\n' "${PKGS[@]}" | grep -q '^mesa-vulkan-drivers='; then
  PKGS+=("mesa-vulkan-drivers/$CODENAME-backports")
fi
echo "lavapipe: fetching ${PKGS[*]}"
(cd "$WORK/debs" && apt-get "${APT_OPTS[@]}" -qq download "${PKGS[@]}")
for deb in "$WORK"/debs/*.deb; do
  dpkg -x "$deb" "$WORK/root"
done

# ------------------------------------------------------------------------------------------ the lavapipe ICD
LVP=$(find "$WORK/root" -name libvulkan_lvp.so -print -quit)
if [ -z "$LVP" ]; then
  echo "lavapipe: libvulkan_lvp.so is not in the fetched packages" >&2
  exit 1
fi
LIBDIR_REL=$(dirname "${LVP#"$WORK"/}")
# keep only lavapipe: drop the hardware drivers, their manifests and the layers (not on any search path anyway)
find "$WORK/root" -name 'libvulkan_*.so' ! -name libvulkan_lvp.so -delete
find "$WORK/root" -name 'libVkLayer_*.so' -delete
rm -rf "$WORK/root/usr/share/vulkan/explicit_layer.d" "$WORK/root/usr/share/vulkan/implicit_layer.d" \
  "$WORK/root/usr/share/doc" "$WORK/root/usr/share/bug" "$WORK/root/usr/share/lintian"
find "$WORK/root/usr/share/vulkan/icd.d" -name '*.json' ! -name 'lvp_icd*.json' -delete 2>/dev/null || true

# every library the driver needs must resolve (from the system or from the unpacked packages)
MISSING=$(LD_LIBRARY_PATH="$(dirname "$LVP")" ldd "$LVP" | awk '/not found/ {print $1}')
if [ -n "$MISSING" ]; then
  echo "lavapipe: libraries still missing for libvulkan_lvp.so: $MISSING" >&2
  exit 1
fi

VERSIONS=$(for deb in "$WORK"/debs/*.deb; do
  printf '%s %s bytes\n' "$(dpkg-deb -W --showformat='${Package} ${Version}' "$deb")" "$(stat -c %s "$deb")"; done)
rm -rf "$WORK/apt" "$WORK/debs"

# move into place, then write the files that name absolute paths
rm -rf "$DEST"
mv "$WORK" "$DEST"
LIBDIR="$DEST/$LIBDIR_REL"
API=$(sed -n 's/.*"api_version": *"\([^"]*\)".*/\1/p' "$DEST"/root/usr/share/vulkan/icd.d/lvp_icd*.json | head -n1)
cat > "$DEST/lvp_icd.json" <<EOF
{
    "ICD": {
        "api_version": "${API:-1.3.0}",
        "library_path": "$LIBDIR/libvulkan_lvp.so"
    },
    "file_format_version": "1.0.0"
}
EOF
cat > "$DEST/env.sh" <<EOF
# Written by scripts/setup_lavapipe.sh: use Mesa's software Vulkan driver (lavapipe) unpacked in $DEST.
export VK_ICD_FILENAMES="$DEST/lvp_icd.json"
export VK_DRIVER_FILES="$DEST/lvp_icd.json"
export LD_LIBRARY_PATH="$LIBDIR\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
EOF
cat > "$DEST/env.json" <<EOF
{"icd": "$DEST/lvp_icd.json", "libdir": "$LIBDIR", "packages": [$(printf '%s\n' "$VERSIONS" | sed 's/.*/"&"/' | paste -sd,)]}
EOF
{ echo "$STAMP_FORMAT"; printf '%s\n' "$VERSIONS"; } > "$DEST/installed"
echo "lavapipe: installed in $DEST ($(du -sh "$DEST" | cut -f1)); use: . $DEST/env.sh"
