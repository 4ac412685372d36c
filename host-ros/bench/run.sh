#!/usr/bin/env bash
# The node's latency and highest loss-free rate beside the transport floor, in one run:
#
#   host-ros/bench/run.sh [ARGS...]      # ARGS go to `dds_peer.py bench` (--sizes, --count, --rates, --seconds)
#
# Builds the node (release), creates a loopback-only network namespace (deleted on exit, also on
# failure: DDS discovery never leaves the machine), and runs host-ros/tests/dds_peer.py's `bench`
# inside it: for each L x D (default 1x512 and 256x2048) the node, then the Python cyclonedds echo
# peer (the transport floor), each between the same Python cyclonedds driver. The CPU comes first.
# Needs root, iproute2 and a Python with cyclonedds, numpy and torch (VLAC_ROS_PYTHON, else .venv).
set -euo pipefail
cd "$(dirname "$0")/../.."
py=${VLAC_ROS_PYTHON:-.venv/bin/python}
target=${CARGO_TARGET_DIR:-target}
cargo build --release --quiet -p vla-corrector-ros
ns=vlacrosbench$$
work=$(mktemp -d)
cleanup() { ip netns delete "$ns" 2>/dev/null || true; rm -rf "$work"; }
trap cleanup EXIT
ip netns add "$ns"
ip netns exec "$ns" ip link set lo up
ip netns exec "$ns" ip link set lo multicast on
ip netns exec "$ns" ip route add 224.0.0.0/4 dev lo
ip netns exec "$ns" "$py" host-ros/tests/dds_peer.py bench \
  --node-bin "$target/release/vla-corrector-ros" --work "$work" "$@"
