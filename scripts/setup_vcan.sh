#!/bin/sh
# Set up a local virtual SocketCAN bus (default vcan0) for `rcbench ... --crane-channel socketcan:vcan0`
# and the socketcan tests.  Needs root and the kernel's vcan module; says so and exits 1 where it is absent.
set -eu
IFACE="${1:-vcan0}"
if ip link show "$IFACE" >/dev/null 2>&1; then
    ip link set up "$IFACE"
    echo "$IFACE: already present, up"
    exit 0
fi
if ! modprobe vcan 2>/dev/null; then
    echo "setup_vcan: the kernel has no vcan module here (modprobe vcan failed); socketcan tests will skip" >&2
    exit 1
fi
ip link add dev "$IFACE" type vcan
ip link set up "$IFACE"
echo "$IFACE: created, up"
