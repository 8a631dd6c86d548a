"""Small fmpy drivers for the FMU tests: load an FMU instance and run the closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from morphsim.scenario import MEASUREMENTS, SHAPE


class Instance:
    """An instantiated FMU with its value references by name, and the messages it logged."""

    def __init__(self, fmu: Path, name: str, unzip_dir: str | None = None,
                 messages: list | None = None) -> None:  # fmt: skip
        self.md = read_model_description(str(fmu))
        self.dir = unzip_dir or extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = [] if messages is None else messages

        def logger(component, instance, status, category, message):
            self.messages.append((status, message.decode(errors="replace")))

        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self.callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self.callbacks.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)  # fmt: skip
        self.fmu.instantiate(loggingOn=True, callbacks=self.callbacks)

    def log_text(self) -> str:
        return "\n".join(m for _, m in self.messages)

    def get(self, names) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names, values) -> None:
        self.fmu.setReal([self.vr[n] for n in names], list(values))

    def start(self, t0: float = 0.0) -> None:
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def closed_loop(schedule: Instance, aircraft: Instance, controller: Instance, t_end: float,
                h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Gauss-Seidel: schedule -> aircraft and controller; aircraft -> controller -> aircraft.

    Returns times, measurements (n, 5) and commands (n, 2) at the communication points.
    """

    def exchange():
        s = schedule.get(SHAPE)
        aircraft.set(SHAPE, s)
        controller.set(("sweep_ratio", "span_ratio"), (s[0], s[3]))
        y = aircraft.get(MEASUREMENTS)
        controller.set(MEASUREMENTS, y)
        u = controller.get(("elevator_deg", "throttle_pct"))
        aircraft.set(("elevator_deg", "throttle_pct"), u)
        return y, u

    for unit in (schedule, aircraft, controller):
        unit.start()
    exchange()
    for unit in (schedule, aircraft, controller):
        unit.fmu.exitInitializationMode()
    n = round(t_end / h)
    Y, U = np.empty((n + 1, 5)), np.empty((n + 1, 2))
    for k in range(n + 1):
        Y[k], U[k] = exchange()
        if k < n:
            for unit in (schedule, aircraft, controller):
                unit.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    return np.arange(n + 1) * h, Y, U
