#!/usr/bin/env bash
# Run a `more` command on a clean checkout of COMMIT, so that its record names a commit in history with a clean tree
# while this checkout goes on changing (a long run beside ongoing work):
#
#   scripts/run_at_commit.sh HEAD more apply specs/push_t.yaml name=x 'eval.training_seeds=[0,1,2]' --record x
#
# The checkout is a detached git worktree under $MORE_WORKTREES (default: ../more-worktrees/SHA, made once, reused;
# nothing in it is deleted). It runs with this checkout's .venv, whose editable install points at this checkout's
# plugins/: a folder beside the worktree makes `more_plugins` the worktree's own, so that the run imports, and its
# record fingerprints, the commit's plugins and not whatever this checkout holds meanwhile. Records the run writes
# are copied into this checkout's results/records/ (over an existing one only with --overwrite-record; else it is
# reported and left).
set -euo pipefail
if [ $# -lt 3 ] || [ "$2" != more ]; then
  echo "usage: $0 COMMIT more SUBCOMMAND ARGS..." >&2
  exit 2
fi
here=$(cd "$(dirname "$0")/.." && pwd)
sha=$(git -C "$here" rev-parse --verify "$1^{commit}")
shift 2
root=${MORE_WORKTREES:-$here/../more-worktrees}
wt=$root/${sha:0:12}
shim=$wt.shim
mkdir -p "$root"
if [ ! -d "$wt" ]; then
  git -C "$here" worktree add --detach "$wt" "$sha" >/dev/null
fi
if [ "$(git -C "$wt" rev-parse HEAD)" != "$sha" ]; then
  echo "$wt is not at $sha; remove it (git worktree remove) or set MORE_WORKTREES" >&2
  exit 2
fi
mkdir -p "$shim"
ln -sfn "$wt/plugins" "$shim/more_plugins"
mkdir -p "$wt/results/records"
stamp=$(mktemp)
overwrite=no
for a in "$@"; do [ "$a" = --overwrite-record ] && overwrite=yes; done
set +e
(cd "$wt" && PYTHONPATH="$shim${PYTHONPATH:+:$PYTHONPATH}" "$here/.venv/bin/python" -m more_framework.cli "$@")
rc=$?
set -e
while IFS= read -r f; do
  name=$(basename "$f")
  if [ -e "$here/results/records/$name" ] && [ $overwrite = no ]; then
    echo "record $name: $here/results/records/$name exists, left as it is; the new one is $f" >&2
  else
    cp "$f" "$here/results/records/$name"
    echo "record $name copied into results/records/"
  fi
done < <(find "$wt/results/records" -maxdepth 1 -name '*.json' -newer "$stamp")
rm -f "$stamp"
exit $rc
