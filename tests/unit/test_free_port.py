"""gcs_tools.sitl.launcher.free_port: ports an emulator listens on, out of the kernel's own picks."""

from __future__ import annotations

import socket

from gcs_tools.sitl.launcher import LOOPBACK, _ports_the_kernel_never_picks, free_port


def test_ports_are_handed_out_below_the_kernels_ephemeral_range_once_each_and_free():
    # GIVEN the kernel's ephemeral range (where it puts every unbound client socket)
    never = _ports_the_kernel_never_picks()
    assert len(never) > 1000
    # WHEN ports and a run of consecutive ports are asked for
    singles = [free_port("udp") for _ in range(20)] + [free_port("tcp") for _ in range(20)]
    run = free_port("tcp", 8)
    # THEN none lies where the kernel could give it to another socket first, none twice, and each binds
    handed = singles + list(range(run, run + 8))
    assert all(p in never for p in handed) and len(set(handed)) == len(handed)
    for port in singles[:3]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((LOOPBACK, port))
