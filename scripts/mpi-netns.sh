#!/usr/bin/env bash
# Two "hosts" on one machine: a training job across two network namespaces over real TCP.
#
#   sudo scripts/mpi-netns.sh [walker train arguments...]
#
# Makes namespaces walker-a (10.99.0.1) and walker-b (10.99.0.2) joined by a veth pair, writes
# a hostfile naming the two addresses, and starts `mpirun` inside walker-a. Open MPI's rsh
# launcher reaches the "remote" host through an agent script that runs its daemon with
# `ip netns exec walker-b` instead of ssh, so rank 1 lives in the other namespace and every
# byte between the ranks crosses the veth pair through Open MPI's TCP transport. Everything
# is torn down on exit. Needs root (network namespaces), iproute2 and a walker built with
# `--features mpi` (WALKER=path/to/walker, default target/release/walker).
#
# `--bind-to none`: each "host" believes it owns every core and would pin its rank to core 0,
# so both ranks would share one core of this machine.
#
# On a real cluster the same job is a hostfile and one command (see docs/mpi.md):
#   mpirun --hostfile hosts -np 2 --mca btl tcp,self walker train -c configs/ppo.toml
set -euo pipefail

WALKER=$(realpath "${WALKER:-target/release/walker}")
NS_A=walker-a
NS_B=walker-b
A=10.99.0.1
B=10.99.0.2
WORK=$(mktemp -d)

cleanup() {
    ip netns del "$NS_A" 2>/dev/null || true
    ip netns del "$NS_B" 2>/dev/null || true
    rm -rf "$WORK"
}
trap cleanup EXIT

ip netns add "$NS_A"
ip netns add "$NS_B"
ip link add walker-va type veth peer name walker-vb
ip link set walker-va netns "$NS_A"
ip link set walker-vb netns "$NS_B"
ip -n "$NS_A" addr add "$A/24" dev walker-va
ip -n "$NS_B" addr add "$B/24" dev walker-vb
for ns in "$NS_A" "$NS_B"; do
    ip -n "$ns" link set lo up
done
ip -n "$NS_A" link set walker-va up
ip -n "$NS_B" link set walker-vb up

# The launcher's "ssh": Open MPI calls it as `agent <host> <command line>`.
cat > "$WORK/netns-rsh" <<EOF
#!/bin/sh
host=\$1
shift
case "\$host" in
    $A) ns=$NS_A ;;
    $B) ns=$NS_B ;;
    *) echo "netns-rsh: unknown host \$host" >&2; exit 1 ;;
esac
exec ip netns exec "\$ns" sh -c "\$*"
EOF
chmod +x "$WORK/netns-rsh"
printf '%s slots=1\n%s slots=1\n' "$A" "$B" > "$WORK/hosts"

export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
ip netns exec "$NS_A" mpirun \
    --hostfile "$WORK/hosts" -np 2 \
    --mca plm_rsh_agent "$WORK/netns-rsh" \
    --bind-to none \
    --mca btl tcp,self \
    --mca btl_tcp_if_include 10.99.0.0/24 \
    --mca oob_tcp_if_include 10.99.0.0/24 \
    -x OMPI_ALLOW_RUN_AS_ROOT -x OMPI_ALLOW_RUN_AS_ROOT_CONFIRM \
    --wdir "$PWD" \
    "$WALKER" "$@"
