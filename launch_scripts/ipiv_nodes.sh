#!/usr/bin/env bash
# launch_scripts/ipiv_nodes.sh: start the simulator, noise injector and IPIV policy as three
# processes with one set of arguments; Ctrl-C (or SIGTERM) stops all three, and so does killing
# this script outright (SIGKILL): the nodes die with it (IPIV_DIE_WITH_PARENT, see
# src/ros/launch/orphans.rs).
#   launch_scripts/ipiv_nodes.sh [--sigma S] [--mode M] [--episodes N] [--clock lockstep|real-time]
#                                [--kf-sigma auto|S] [--fault SPEC] [--physics NAME=V,...]
# IPIV names the binary (default: target/debug/ipiv, else `ipiv` on PATH). ROS_DOMAIN_ID and
# ROS_AUTOMATIC_DISCOVERY_RANGE are honoured as in ROS 2. Without --episodes the simulator
# runs until stopped. `ipiv run` does the same and also prints each episode's statistics.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
bin="${IPIV:-}"
if [ -z "$bin" ]; then
  if [ -x "$here/target/debug/ipiv" ]; then bin="$here/target/debug/ipiv"; else bin=ipiv; fi
fi
sigma=0.1 mode=none clock=lockstep episodes=() kf_sigma=auto fault=none physics=
while [ "$#" -gt 0 ]; do
  case "$1" in
    --sigma) sigma="$2"; shift 2 ;;
    --mode) mode="$2"; shift 2 ;;
    --clock) clock="$2"; shift 2 ;;
    --episodes) episodes=(--episodes "$2"); shift 2 ;;
    --kf-sigma) kf_sigma="$2"; shift 2 ;;
    --fault) fault="$2"; shift 2 ;;
    --physics) physics="$2"; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
done
pids=()
export IPIV_DIE_WITH_PARENT=$$
stop() { kill -INT "${pids[@]}" 2>/dev/null || true; wait; }
trap stop INT TERM
# The policy's state estimator (modes estimate, filtered) is told nothing unless --kf-sigma S.
"$bin" policy --mode "$mode" --kf-sigma "$kf_sigma" & pids+=($!)
"$bin" noise --sigma "$sigma" --fault "$fault" & pids+=($!)
"$bin" sim --clock "$clock" --physics "$physics" "${episodes[@]}" & pids+=($!)
# The simulator ends the run (after --episodes); then stop the other two.
wait "${pids[2]}" || true
stop
