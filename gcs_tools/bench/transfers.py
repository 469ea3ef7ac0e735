"""``python -m gcs_tools bench-mavlink transfers``: how fast files and logs come down, in lockstep and in real time.

For each clock mode, one emulated vehicle with a log of ``--size-mb`` MB planted in its log directory
(``<state dir>/log/bench/flight.ulg``, also ``/log/bench/flight.ulg`` over FTP), downloaded by:

- MAVSDK's LogFiles (LOG_REQUEST_DATA in chunks, LOG_DATA of 90 bytes),
- MAVSDK's Ftp with bursts (BurstReadFile, 239 bytes a packet) and without (one ReadFile per packet).

Every download is checked byte for byte; the figures are printed, never asserted. The autopilot paces
LOG_DATA and burst packets per control tick (``fcu.mavlink.log_transfer`` / ``fcu.mavlink.ftp``), so
in real time the figures show that pace; in lockstep the ticks run as fast as the two processes go.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
import time
from pathlib import Path

from gcs_tools.sitl.launcher import Emulator, EmulatorOptions, free_port

LOG_PATH = "bench/flight.ulg"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--size-mb", type=float, default=1.0, help="size of the log and file (default 1 MB)")
    parser.add_argument("--modes", default="lockstep,realtime", help="clock modes, comma separated")
    parser.add_argument("--max-time", type=float, default=120.0, help="bound on each download, wall seconds")




def _line(what: str, size: int, seconds: float | None, ok: bool) -> str:
    if seconds is None:
        return f"    {what:<34} failed"
    return (f"    {what:<34} {seconds:7.2f} s  {size / seconds / 1e3:8.0f} kB/s"
            + ("" if ok else "   (bytes differ!)"))


async def _mavsdk_downloads(url: str, content: bytes, out: Path, bound_s: float) -> list[str]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.ftp import FtpAsync
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync

    lines = []
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=10.0)
        logs = LogFilesAsync(system)
        entries = await asyncio.wait_for(logs.get_entries(), 10.0)

        async def log_download() -> Path:
            async for _ in logs.download_log_file(entries[0], str(out / "log.ulg")):
                pass
            return out / "log.ulg"

        ftp = FtpAsync(system)

        async def ftp_download(burst: bool) -> Path:
            target = out / ("burst" if burst else "read")
            target.mkdir(exist_ok=True)  # MAVSDK's burst download does not make it
            async for _ in ftp.download(f"/log/{LOG_PATH}", str(target), burst):
                pass
            return target / Path(LOG_PATH).name

        for what, job in (("MAVSDK LogFiles", log_download), ("MAVSDK Ftp, burst", lambda: ftp_download(True)),
                          ("MAVSDK Ftp, ReadFile", lambda: ftp_download(False))):
            started = time.perf_counter()
            try:
                path = await asyncio.wait_for(job(), bound_s)
                seconds = time.perf_counter() - started
                lines.append(_line(what, len(content), seconds, path.read_bytes() == content))
            except Exception as exc:  # a person at the terminal: say what failed, go on with the rest
                lines.append(_line(what, len(content), None, False) + f" ({type(exc).__name__}: {exc})")
    return lines


def run(args: argparse.Namespace) -> int:
    size = int(args.size_mb * 1_000_000)
    content = os.urandom(size)
    print(f"bench-mavlink transfers: a {size / 1e6:g} MB log, downloaded whole by each client, loopback UDP")
    for mode in [m.strip() for m in args.modes.split(",") if m.strip()]:
        if mode not in ("lockstep", "realtime"):
            print(f"  unknown mode {mode!r} (lockstep, realtime)")
            return 2
        with tempfile.TemporaryDirectory(prefix="bench_transfers_") as tmp:
            directory = Path(tmp)
            log = directory / "state" / "0" / "log" / LOG_PATH
            log.parent.mkdir(parents=True)
            log.write_bytes(content)
            options = EmulatorOptions(lockstep=mode == "lockstep", zenoh_base_port=free_port("tcp"),
                                      gcs_base_port=0,  # one client: MAVSDK on the API port
                                      api_base_port=free_port("udp"), state_dir=directory / "state",
                                      log_dir=directory / "logs", start="0,0,0")
            emulator = Emulator(options)
            try:
                emulator.start()
                emulator.wait_ready(20.0)
                print(f"  {mode}:")
                (directory / "out").mkdir()
                for line in asyncio.run(_mavsdk_downloads(emulator.mavsdk_url(), content, directory / "out",
                                                          args.max_time)):
                    print(line)
            finally:
                emulator.stop()
    return 0
