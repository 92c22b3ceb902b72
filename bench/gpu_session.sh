#!/usr/bin/env bash
# One GPU session of issue 10, run on the device machine after the bundle (../shared/device/make-bundle.sh) is in:
#   bash bench/gpu_session.sh bench     # physics + env + training-throughput benches  (~4 min); env_gpu.json's
#                                       # reset_captured says whether the sync-free masked reset was captured
#   bash bench/gpu_session.sh train     # train on synthetic:train for $TRAIN_S seconds (or $TRAIN_MIN minutes),
#                                       # evaluate on synthetic:heldout, then the env bench again (warm kernel cache;
#                                       # SKIP_ENV=1 skips it; SWEEP=1 runs the sweep bench instead); RESUME=ckpt
#                                       # continues a run; TRAIN_ARGS="--set ... --task-set ..." overrides
#   bash bench/gpu_session.sh ab        # two trainings side by side on the one GPU for TRAIN_S seconds each
#                                       # (TRAIN_ARGS_A / TRAIN_ARGS_B, NUM_ENVS each, RESUME= for both), each evaluated
#                                       # on synthetic:heldout: an A/B of a training change in one call
#   bash bench/gpu_session.sh cont      # on the same warm machine after `ab`: continue the better of a / b (score:
#                                       # worse of held-out mean / 0.05 and free_motion_00 / 0.04) for TRAIN_S at
#                                       # NUM_ENVS with its own arguments, evaluate, then the sweep bench (its kernels
#                                       # compiled during the training)
#   bash bench/gpu_session.sh chunk     # one short piece of a long training (TRAIN_S, default 200 s, NUM_ENVS,
#                                       # TRAIN_ARGS): continues /tmp/keep/run/model_latest.pt if an earlier chunk on
#                                       # this machine left one, else $RESUME; trains there and returns
#                                       # it with history.json (EVAL=1: also plays synthetic:heldout on the GPU; SCORE=1:
#                                       # bench/score_policy.py on all CPU cores -> score.json, ~1-2 min). Every training
#                                       # call of sessions 4 and 5 was taken back (4 of 4), so chunks lose at most
#                                       # one piece: carry the last returned checkpoint into a fresh machine's bundle
#   bash bench/gpu_session.sh kernels   # bench/exo.py and bench/controller.py on the GPU (~2 min warm, up to ~8 min
#                                       # on a fresh machine's cold kernel cache): exo_gpu.json,
#                                       # controller_gpu.json
#   bash bench/gpu_session.sh table4    # the paper's Table IV at scale (T4_MIN minutes per policy, T4_FAMILIES,
#                                       # NUM_ENVS, T4_JOINT: the shipped policy unless "train", T4_TIMEOUT);
#                                       # resumable on the warm machine: repeat until table4.json comes back
# Before a session: `python bench/warp_cache.py --out build/wcache` on the dev box (~5 min; rebuild after code
# changes to Warp kernels) and carry it with p3 (see the warp-cache lines below the nvidia-smi line).
# Order for a session (after the three bundle calls; the env bench was run in session 13, H200, env / raw 0.93 at
# 1 024 worlds, so it can be skipped): `chunk` with a recipe from docs/design.md's "what is left to try" (session
# 19 ran the A settings with a fixed rate, TRAIN_ARGS="--set algorithm.num_learning_epochs=1 --set
# algorithm.schedule=fixed --set algorithm.learning_rate=3e-4 --task-set rsi_noise_rad=0.1 --task-set
# rsi_clip_weight=duration --task-set sigma_p_min=0.005 --task-set sigma_v_min=0.5", three chunks of 360 / 440 /
# 480 s: held-out 0.164-0.225, worse than the adaptive rate's 0.122; session 24 the adaptive rate with
# desired_kl 0.005, 430 + 470 s, then 420 s without the start noise: 0.139, then 0.121; none beat the shipped
# 0.108, docs/design.md), SCORE=1, repeated back to back while device time lasts (session 19 scored on the dev
# box instead: play.py on the 9 held-out clips takes ~2 min); each chunk's
# score.json (bench/score_policy.py on the host's cores: held-out RMSE, free_motion_00's worst 10-s window, the
# elbow recovery rows, against the shipped policy, `verdict.ship`) says whether its checkpoint would ship; the
# dev box re-scores a candidate before it goes into assets/; `table4` if time is left.
# Sizes of a call (H100, session 6; H200, session 13): bundle parts p1/p2 0.3 s each; p3's install plus a cold-cache
# env bench at 8192/1024/4096 worlds 126-130 s; the same bench with training columns on the warm machine 70 s;
# train.py's start and export add ~80 s to TRAIN_S (SCORE=1 up to 240 s more), so a call of L seconds takes
# TRAIN_S <= L - 100 - what ran before it in the call (session 13's first chunk was stopped at the 600-s limit
# inside the export); the first training on a machine also compiles mujoco_warp's kernels: session 23's chunk at
# 16 384 envs with TRAIN_S=400 was stopped in its export at 550 s (train.py's timeout is now TRAIN_S + 200), so
# there keep TRAIN_S <= L - 200 without the prebuilt cache; with it (session 24, 8 192 envs) 43 of the 48 modules
# loaded from it and the other 5 compiled in 25 s: TRAIN_S=430 took 542 s with the install and the export (those
# 5, tiled kernels hashed with their CUDA block size, are prebuilt since; all 48 hashes match that log).
# DEVICE=cpu runs the training parts on the CPU (a dry run of this script). Everything lands in $OUT (at most 8
# files come back): session.log and the JSON / checkpoint files named below.
# A second INIT, tried in session 14 (docs/design.md "Table IV at scale, and PPO from DAgger student F"):
# `INIT=assets/init/dagger_energy_h20_policy.pt WARMUP=200`, 430 s: held-out 0.048 -> 0.103, worst window 0.58 ->
# 0.62, 57.6 N m: F is brittle under PPO's action noise (stochastic training RMSE 0.125 with its actor frozen) and
# 200 critic iterations left the value loss at ~62; the adaptive rate fell to 1e-5 after two updates. Before trying
# it again: a student distilled with `--action-noise` (DART), WARMUP >= 1000, a fixed small rate.
# Table IV was run in session 14 (`T4_MIN=1`, two calls); at equal budget (T4_MIN=5.3, one ~410-s call per family,
# T4_FAMILIES=<one family>) in sessions 16-18: bench/results/table4_equal_budget_h100.json.
# INIT: the training checkpoint of the PPO policy shipped until session 25 (iteration 849) was lost with session 6's
# machine; its exported actor is in the repo (assets/wearer/policy.pt; assets/policy/ is DAgger student M since
# session 25, which PPO degrades, docs/design.md), so `INIT=assets/wearer/policy.pt` plus TRAIN_ARGS with
# "--set actor.distribution_cfg.init_std=0.5 --task-set sigma_p0=0.005 --task-set sigma_v0=0.5" (its std and a
# reward scale near its errors) continues from it; the first `chunk` uses INIT, the later ones /tmp/keep. Once
# a policy is shipped with its assets/policy/train_state.pt (every export writes one), RESUME= that file instead.
# RESUME: every device call that carried the checkpoint as its own path (carry ["gpu_in"]) was taken back before
# it finished (5 of 5, 2026-12-13), every call without it completed; carry it inside a bundle part instead
# (cp gpu_in/resume.pt .devstage/p3/ before the first call: recv.sh copies it to /tmp/stage/, so
# RESUME=/tmp/stage/resume.pt in the later calls).
set -uo pipefail
[ ! -f /tmp/atp-env.sh ] || source /tmp/atp-env.sh   # the bundle's environment (absent in a CPU dry run)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
OUT=${OUT:-out/gpu}; mkdir -p "$OUT"
ONE_EPOCH="--set algorithm.num_learning_epochs=1"  # the default TRAIN_ARGS: MuscleMimic's single PPO epoch
log="$OUT/session.log"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv >> "$log" 2>&1
# a kernel cache prebuilt on the dev box (`python bench/warp_cache.py --out build/wcache`, ~5 min, ~12 MB; not
# under .devstage/, which make-bundle.sh deletes; carry [".devstage/p3", "build/wcache"] in the third bundle call:
# 36.4 + 12.1 MB with the 12.7-MB tree is 61.2 of the 67.1 MB (64 MiB) a call carries, session 24):
# each module's folder copied into Warp's cache folder whole (copy, then rename) unless it is there; a module whose
# code changed since has another hash and is compiled here as before. The files are CUBIN: Warp loads those where
# the driver is older than its NVRTC (H100s of session 23: driver 13.0, NVRTC 13.4), else it looks for PTX.
if [ -d build/wcache ]; then
  wcache=$(python -c "import warp as wp; wp.config.log_level = wp.LOG_ERROR; wp.init(); print(wp.config.kernel_cache_dir)" 2>/dev/null | tail -n 1)
  if [ -n "$wcache" ] && mkdir -p "$wcache"; then
    copied=0
    for d in build/wcache/wp_*/; do
      n=$(basename "$d")
      [ -e "$wcache/$n" ] || { cp -r "$d" "$wcache/.$n.$$" && mv "$wcache/.$n.$$" "$wcache/$n" && copied=$(( copied + 1 )); }
    done
    echo "== warp cache: $copied of $(ls -d build/wcache/wp_*/ | wc -l) prebuilt modules copied into $wcache" >> "$log"
  else
    echo "== warp cache: skipped (Warp's cache folder not found)" >> "$log"
  fi
fi
# train_run DIR SECONDS ENVS ARGS...: one train.py run on $MOTIONS, default synthetic:train (e.g.
# MOTIONS=synthetic:train+extra/free_motion/16 adds sixteen 4-min free motions outside the library; RESUME= continues
# a checkpoint)
# (else INIT=policy.pt warm-starts the actor, the critic trained alone for WARMUP iterations, default 400 (~2 min
# at 8192 envs), at lr 1e-3 without value clipping: on the CPU its value loss fell 127 -> 14 in 75 such iterations,
# and after 100 of them continued PPO degraded the held-out tracking more than after 400, docs/design.md)
train_run() {
  local dir=$1 secs=$2 envs=$3 start=(); shift 3
  if [ -n "${RESUME:-}" ]; then start=(--resume "$RESUME")
  elif [ -n "${INIT:-}" ]; then start=(--init-policy "$INIT" --critic-warmup "${WARMUP:-400}" --critic-warmup-lr 1e-3); fi
  timeout $(( secs + 200 )) python train.py --device "${DEVICE:-cuda}" --num-envs "$envs" --max-iterations 100000 \
    --max-minutes "$(python -c "print($secs / 60)")" --motions "${MOTIONS:-synthetic:train}" --log-dir "$dir" \
    "${start[@]}" "$@"
}
# heldout DIR JSON: play the run's checkpoint on synthetic:heldout (its exported actor is dropped: re-exported on
# the CPU from the checkpoint, which keeps the file count low)
heldout() {
  rm -rf "$1/exported"
  timeout 150 python play.py --motion synthetic:heldout --checkpoint "$1/model_latest.pt" --json "$2"
}
# the sweep bench (bench/sweep.py): sweep_warm compiles its kernels in the background (e.g. during a training),
# sweep_bench waits for that and measures
sweep_warm() {
  timeout 200 python bench/sweep.py --device cuda:0 --nworld 64 --steps 20 --single-steps 20 > /tmp/sweep_warm.log 2>&1 &
}
sweep_bench() {
  wait
  timeout "${SWEEP_S:-150}" python bench/sweep.py --device cuda:0 --nworld 8192 65536 --steps 500 \
    --single-steps 300 --out "$OUT/sweep_gpu.json" >> "$log" 2>&1
}
case "${1:-bench}" in
  bench)   # SKIP_PHYSICS=1: only the env / training bench (raw physics is measured inside it too)
    [ -n "${SKIP_PHYSICS:-}" ] || timeout 240 python bench/physics.py --device cuda:0 --nworld 1024 8192 32768 --steps 100 \
      --rollout-worlds 256 --rollout-steps 100 --out "$OUT/physics_gpu.json" >> "$log" 2>&1
    timeout 300 python bench/env_step.py --device cuda:0 --nworld 8192 1024 4096 --steps 30 --train-iters 3 \
      --train-set algorithm.num_learning_epochs=1 --out "$OUT/env_gpu.json" >> "$log" 2>&1  # env_h100_v7/v8
    ;;
  kernels)   # the exo-dynamics and passivity-controller benches (GPU rows: sessions 22-24; 24 s with the
    # carried prebuilt cache in session 24; without it a fresh machine compiled the exo module for ~200 s before
    # commit 99d37be, ~65 s expected after it, and the controller module for 12 s: then give the call 300 s;
    # WORLDS overrides the world counts, e.g. for a CPU dry run: DEVICE=cpu WORLDS="16 64")
    dev=${DEVICE:-cuda}; [ "$dev" = cpu ] || dev=cuda:0
    # shellcheck disable=SC2086
    timeout 240 python bench/exo.py --device "$dev" --nworld ${WORLDS:-1024 16384 65536 262144} \
      --out "$OUT/exo_gpu.json" >> "$log" 2>&1
    # shellcheck disable=SC2086
    timeout 240 python bench/controller.py --device "$dev" --nworld ${WORLDS:-1024 16384 65536} \
      --out "$OUT/controller_gpu.json" >> "$log" 2>&1
    ;;
  train)   # SWEEP=1: the sweep bench after the training instead of the env bench
    [ -z "${SWEEP:-}" ] || sweep_warm
    # shellcheck disable=SC2086
    train_run "$OUT/run" "${TRAIN_S:-$(( ${TRAIN_MIN:-7} * 60 ))}" "${NUM_ENVS:-8192}" \
      ${TRAIN_ARGS:-$ONE_EPOCH} >> "$log" 2>&1
    heldout "$OUT/run" "$OUT/play_heldout.json" >> "$log" 2>&1
    [ -z "${SWEEP:-}" ] || sweep_bench
    [ -n "${SKIP_ENV:-}${SWEEP:-}" ] || timeout 90 python bench/env_step.py --device cuda:0 --nworld 1024 8192 --steps 30 \
      --out "$OUT/env_gpu.json" >> "$log" 2>&1
    ;;
  ab)
    for v in a b; do
      args=TRAIN_ARGS_${v^^}
      # shellcheck disable=SC2086
      train_run "$OUT/$v" "${TRAIN_S:-300}" "${NUM_ENVS:-4096}" ${!args:-} > "/tmp/train_$v.log" 2>&1 &
      sleep 20   # the second one finds the first one's kernels in the cache
    done
    wait
    for v in a b; do heldout "$OUT/$v" "$OUT/play_$v.json" > "/tmp/play_$v.log" 2>&1 & done
    wait
    for v in a b; do
      { args=TRAIN_ARGS_${v^^}; echo "== $v: ${!args:-}"; grep -v "^it " "/tmp/train_$v.log" | tail -5
        grep "^it " "/tmp/train_$v.log" | awk 'NR % 50 == 1'; grep "^it " "/tmp/train_$v.log" | tail -2
        cat "/tmp/play_$v.log"; } >> "$log"
      mkdir -p "/tmp/ab_keep/$v"; cp "$OUT/$v/model_latest.pt" "$OUT/play_$v.json" "/tmp/ab_keep/$v/"
      printf '%s' "${!args:-}" > "/tmp/ab_keep/$v/args"
    done
    ;;
  cont)
    best=$(python - <<'PY'
import json
def score(v):
    d = json.load(open(f"/tmp/ab_keep/{v}/play_{v}.json"))
    free = [c["rmse_mean_rad"] for c in d["clips"] if c["motion"].startswith("free_motion")]
    return max(d["rmse_mean_over_clips_rad"] / 0.05, max(free) / 0.04)
print(min("ab", key=score))
PY
)
    echo "== cont: continuing $best: $(cat "/tmp/ab_keep/$best/args")" >> "$log"
    sweep_warm
    # shellcheck disable=SC2046
    RESUME="/tmp/ab_keep/$best/model_latest.pt" train_run "$OUT/run" "${TRAIN_S:-360}" "${NUM_ENVS:-8192}" \
      $(cat "/tmp/ab_keep/$best/args") >> "$log" 2>&1
    heldout "$OUT/run" "$OUT/play_heldout.json" >> "$log" 2>&1
    sweep_bench
    ;;
  chunk)
    keep=${KEEP:-/tmp/keep}   # where the chunks of one machine hand their checkpoint on
    mkdir -p "$keep/run" "$OUT/run"
    # the run trains in $keep/run (train.py saves model_latest.pt every save_interval iterations), so a call
    # killed at its time limit still leaves the next chunk its last checkpoint (session 13 lost one chunk
    # when it trained in $OUT, a fresh folder every call); a background copy every 30 s puts the checkpoints
    # this chunk wrote into $OUT too, so a killed call still returns its latest one
    [ ! -f "$keep/run/model_latest.pt" ] || RESUME=$keep/run/model_latest.pt
    echo "== chunk: resume ${RESUME:-none}, ${TRAIN_S:-200} s" >> "$log"
    stamp=$keep/chunk_start; touch "$stamp"
    fresh() { [ "$keep/run/model_latest.pt" -nt "$stamp" ]; }   # written by this chunk, not an earlier one
    handout() { fresh && cp "$keep/run/model_latest.pt" "$keep/run/history.json" "$OUT/run/" 2>/dev/null; }
    ( while sleep 30; do handout; done ) & copier=$!
    # shellcheck disable=SC2086
    train_run "$keep/run" "${TRAIN_S:-200}" "${NUM_ENVS:-8192}" ${TRAIN_ARGS:-$ONE_EPOCH} \
      >> "$log" 2>&1
    rc=$?
    kill "$copier" 2>/dev/null; wait "$copier" 2>/dev/null
    rm -rf "$keep/run/exported"
    echo "== chunk: train.py exit $rc" >> "$log"
    if [ $rc = 0 ] && fresh; then
      handout
      [ -z "${EVAL:-}" ] || heldout "$OUT/run" "$OUT/play_heldout.json" >> "$log" 2>&1
      # SCORE=1: bench/score_policy.py on the host's CPU cores (held-out clips, the long clip's worst window, the
      # elbow recovery rows, against the shipped policy, with the ship verdict) -> $OUT/score.json
      [ -z "${SCORE:-}" ] || timeout 240 python bench/score_policy.py --policy "$OUT/run/model_latest.pt" --recovery \
        --workers "$(nproc)" --out "$OUT/score.json" 2>> "$log" > /dev/null
    else
      handout || true
      echo "== chunk: training failed or wrote no checkpoint: nothing evaluated or scored" >> "$log"
    fi
    ;;
  distill)  # DAgger students on the host's CPU cores, in the background (setsid: they outlive this call while the
    # machine stays warm): DISTILL_RUNS="name=distill args;name=args" (each adds --out $KEEP/distill/NAME, KEEP default /tmp/keep);
    # `dscore` in a later call waits for them and scores them
    IFS=';' read -ra runs <<< "${DISTILL_RUNS:?DISTILL_RUNS=name=args;...}"
    for r in "${runs[@]}"; do   # every entry checked before any starts
      name=${r%%=*}
      case $name in ""|*/*|"$r") echo "DISTILL_RUNS: '$r' is not name=args" >&2; exit 2 ;; esac
    done
    for r in "${runs[@]}"; do
      name=${r%%=*}
      dir=${KEEP:-/tmp/keep}/distill/$name; rm -rf "$dir"; mkdir -p "$dir"   # no earlier run's history.json
      # shellcheck disable=SC2086
      setsid nohup python -m atp_warp.tasks.distill --out "$dir" ${r#*=} > "$dir/log" 2>&1 < /dev/null &
      echo "== distill $name: ${r#*=}" >> "$log"
    done
    ;;
  dscore)   # wait (at most DSCORE_WAIT s) for the `distill` runs, then score each finished, not yet returned one
    # (bench/score_policy.py on all cores against the shipped policy, which it scores again each time, EMG study
    # included: ~3-4 min a run on 16 cores, so budget one or two runs a call and repeat the call): $OUT/d_NAME_policy.pt
    # and $OUT/d_NAME.json (history + score), 2 files a run, at most 4 runs a call (8 files)
    end=$(( SECONDS + ${DSCORE_WAIT:-300} )); returned=0
    while [ $SECONDS -lt $end ] && pgrep -f "atp_warp.tasks.distill" > /dev/null; do sleep 10; done
    for dir in "${KEEP:-/tmp/keep}"/distill/*/; do
      name=$(basename "$dir")
      [ -f "$dir/history.json" ] || { echo "== dscore $name: no round finished yet"; tail -3 "$dir/log"; continue; }
      if ! python -c "import json, sys; sys.exit(not json.load(open(sys.argv[1])).get('finished'))" "$dir/history.json"
      then   # history.json is rewritten each round: a run still going waits, a stopped one is scored as it is
        pgrep -f -- "tasks.distill --out ${dir%/} " > /dev/null && { echo "== dscore $name: still running"; continue; }
        echo "== dscore $name: stopped early, its last finished round is scored (history.json: finished false)"
      fi
      [ ! -f "$dir/returned" ] || continue
      [ $returned -lt 4 ] || { echo "== dscore $name: next call (8 files a call)"; continue; }
      rm -f "$dir/score.json"   # never an earlier call's, packed with this history
      timeout "${DSCORE_S:-400}" python bench/score_policy.py --policy "$dir/policy.pt" --recovery \
        --workers "$(nproc)" --out "$dir/score.json" 2>> "$log" > /dev/null
      cp "$dir/policy.pt" "$OUT/d_${name}_policy.pt"
      python -c "import json, sys; d = sys.argv[1]; h = json.load(open(d + 'history.json'))
try: sc = json.load(open(d + 'score.json'))
except OSError: sc = None
json.dump({'history': h, 'score': sc}, open(sys.argv[2], 'w'), indent=1)" "$dir" "$OUT/d_$name.json"
      touch "$dir/returned"; returned=$(( returned + 1 ))
      echo "== dscore $name: $(python -c "import json, sys; s = json.load(open(sys.argv[1]))['score'] or {}; print(s.get('verdict'))" "$OUT/d_$name.json")"
    done >> "$log" 2>&1
    mv "$log" "${KEEP:-/tmp/keep}/dscore_session.log"; log=${KEEP:-/tmp/keep}/dscore_session.log   # its tail below: 8 files are the runs'
    ;;
  table4)   # Table IV at scale: joint vs per-family policies, T4_MIN minutes each (one PPO epoch); resumable:
    # repeat the call on the warm machine until table4.json comes back (finished policies stay in /tmp/table4)
    # T4_JOINT: the jointly trained policy (default the shipped one; T4_JOINT=train trains one for T4_MIN too)
    joint=${T4_JOINT:-assets/policy/policy.pt}; [ "$joint" = train ] && joint_arg=() || joint_arg=(--joint "$joint")
    timeout ${T4_TIMEOUT:-560} python -m atp_warp.tasks.table4 --device cuda "${joint_arg[@]}" --num-envs ${NUM_ENVS:-8192} --iterations 100000 \
      --minutes-per-policy ${T4_MIN:-1.5} $ONE_EPOCH --eval-seconds 60 --workers "$(nproc)" --out /tmp/table4 \
      ${T4_FAMILIES:+--families $T4_FAMILIES} >> "$log" 2>&1
    cp /tmp/table4/table4.json /tmp/table4/table4.txt "$OUT/" 2>/dev/null
    ;;
  *)
    echo "gpu_session.sh: unknown mode '$1' (bench, kernels, train, ab, cont, chunk, distill, dscore, table4)" >&2
    exit 2
    ;;
esac
tail -c 3000 "$log"
