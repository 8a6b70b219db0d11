#!/usr/bin/env bash
# Step 3 of README.md in this folder: the final pass of notebooks 00-03 on the finished run
# folder, from the run's clone checked out at COMMIT (the step-2 text commit), at `avx2`.
#
#   bash data/reference/in_progress/final_pass.sh COMMIT        # from the kit's main checkout
#
# It refuses a COMMIT whose notebooks' code cells differ from the run's commit, prints what
# changed in thesis_lib/ and environment/ since the run's commit (review it: only the report,
# the pages and the plots' layout may have changed), keeps sittings 3-4's artefacts aside in
# /work/runs/sittings_3_4, runs the pass (log: /work/runs/reference_run/final_pass.log) and then
# checks it: `cmp` of best_cnn.npy and `compare` against sittings 3-4, whose notebook 00-02
# items must all be "bit-identical". Notebook 04 is step 4's.
set -euo pipefail
COMMIT=${1:?usage: final_pass.sh COMMIT}
MAIN=$(git rev-parse --show-toplevel)
SNAPSHOT=$MAIN/data/reference/in_progress/thesis
RUN=/work/runs/reference_run
FOLDER=$RUN/results/thesis
ASIDE=/work/runs/sittings_3_4
RUN_COMMIT=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))[0]['commit'])" \
    "$SNAPSHOT/sittings.json")

python3 - "$MAIN" "$RUN_COMMIT" "$COMMIT" <<'END'
import json, subprocess, sys
main, old, new = sys.argv[1:]
def code_cells(commit, path):
    text = subprocess.run(["git", "-C", main, "show", f"{commit}:{path}"], check=True,
                          capture_output=True, text=True).stdout
    return ["".join(c["source"]) for c in json.loads(text)["cells"] if c["cell_type"] == "code"]
names = subprocess.run(["git", "-C", main, "ls-tree", "--name-only", new, "notebooks/"],
                       check=True, capture_output=True, text=True).stdout.split()
changed = [n for n in names if n.endswith(".ipynb") and code_cells(old, n) != code_cells(new, n)]
if changed:
    sys.exit(f"code cells changed since the run's commit {old[:7]}: {changed}")
print(f"notebooks' code cells: the same at {new[:7]} as at {old[:7]}")
END
echo "--- what changed in thesis_lib/ and environment/ since ${RUN_COMMIT:0:7} (review it):"
git -C "$MAIN" diff --stat "$RUN_COMMIT" "$COMMIT" -- thesis_lib environment pyproject.toml

# every branch of the main checkout: COMMIT may be on a branch (texts-draft) until the
# reference it describes lands, so that main never names a reference it does not hold
git -C "$RUN/kit" fetch -q "$MAIN" '+refs/heads/*:refs/remotes/kit_main/*'
git -C "$RUN/kit" checkout -q "$COMMIT"
test -x "$RUN/kit/.venv/bin/python" || make -C "$RUN/kit" venv
if [ ! -d "$ASIDE" ]; then
    cp -r "$SNAPSHOT" "$ASIDE"  # sittings 3-4's artefacts of notebooks 00-02 and 04
fi

cd "$RUN/kit"
PYTHONPATH=$PWD .venv/bin/python -m thesis_lib.common.cpu avx2 -- \
    .venv/bin/python -m thesis_lib reproduce --budget thesis --only 00 01 02 03 \
    --results "$RUN/results" > "$RUN/final_pass.log" 2>&1
if cmp "$FOLDER/best_cnn.npy" "$ASIDE/best_cnn.npy"; then echo "best_cnn.npy: the same bytes"
else echo "best_cnn.npy DIFFERS: notebook 02's controllers were evolved with another compressor"; fi
PYTHONPATH=$PWD .venv/bin/python -m thesis_lib compare "$FOLDER" "$ASIDE" | tee "$RUN/final_pass_compare.txt"
