"""``quadsil fly``'s offline comparison, flown in a process of its own while the SIL flight
runs: the flight model (the same airframe, ideal state, no link) and the paper model, with
the same controller (a plug-in built anew there from its spec and parameters).

:class:`OfflineComparison` starts the process (spawned, SIGINT ignored: the fly process
decides) as soon as the run is planned, so that its imports, a first run's compile and the
two offline flights use the CPU the three SIL processes leave; :meth:`result` waits for it,
or stops it by pid when the comparison is skipped (a signal, a controller that failed).
The results are the same as flown in the fly process: both are deterministic.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import signal
from typing import Any


def fly_offline(flight_cfg, offline_cfg, controller) -> tuple[Any, Any, str | None]:
    """(flight model's result, paper model's, None), or (None, None, why) when the
    controller fails offline. ``controller``: runtime/controller_options.FlightController."""
    from quadsil.sim.flight_runner import run_flight
    from quadsil.sim.runner import run_offline

    if controller.kind is not None:
        return run_flight(flight_cfg), run_offline(offline_cfg), None
    from quadsil.control.plugin import ControllerError
    from quadsil.sim.plugin_runner import run_plugin

    record = {"plugin": controller.spec, "plugin_params": controller.params}
    try:
        offline = run_flight(dataclasses.replace(flight_cfg, **record), controller.build())
        paper = run_plugin(dataclasses.replace(offline_cfg, **record), controller.build())
    except ControllerError as exc:
        return None, None, f"the controller failed offline: {exc}"
    return offline, paper, None


def _child(send, flight_cfg, offline_cfg, controller) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the fly process's to handle
    try:
        send.send(fly_offline(flight_cfg, offline_cfg, controller))
    except Exception as exc:  # said in the comparison's place, never a silent gap
        send.send((None, None, f"the offline comparison failed: {type(exc).__name__}: {exc}"))
    finally:
        send.close()


class OfflineComparison:
    """The offline comparison's process (module doc)."""

    def __init__(self, flight_cfg, offline_cfg, controller) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._recv, send = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_child, name="quadsil-fly-offline", daemon=True,
                                 args=(send, flight_cfg, offline_cfg, controller))
        self._proc.start()
        send.close()

    def result(self, skip: str | None = None) -> tuple[Any, Any, str | None]:
        """The comparison's (offline, paper, why not); with ``skip`` the process is stopped
        and (None, None, skip) returned at once."""
        if skip is not None:
            self.stop()
            return None, None, skip
        try:
            out = self._recv.recv()
        except EOFError:
            self._proc.join(5.0)
            out = (None, None, f"the offline comparison's process died "
                               f"(exit code {self._proc.exitcode})")
        self.stop()
        return out

    def stop(self) -> None:
        """Stop the process by pid if it still runs (idempotent)."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        self._recv.close()
