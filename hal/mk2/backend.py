"""The HAL backend "mk2": the driver class for the configured mode."""

from __future__ import annotations

import inspect

from hal.mk2.buffered import Mk2BufferedStream
from hal.mk2.driver import Mk2SerialHardware
from hal.mk2.program import Mk2ProgramHardware


def open_mk2(profile, mode: str = "stream", **settings):
    """The HAL backend "mk2": `hal.mk2.mode` picks stream or program mode; a setting that mode
    does not know is an error that names it and the known ones."""
    buffered = mode == "stream" and settings.get("buffer", True)
    stream = (Mk2BufferedStream, Mk2SerialHardware) if buffered else (Mk2SerialHardware, Mk2BufferedStream)
    classes = {"stream": stream, "program": (Mk2ProgramHardware, Mk2SerialHardware)}
    if mode not in classes:
        raise ValueError(f"hal.mk2.mode: {mode!r} is not 'stream' or 'program'")
    if mode == "stream" and not buffered:
        settings = {k: v for k, v in settings.items() if k not in ("buffer", "record_ticks", "start_span_s")}
    known = {
        name
        for cls in classes[mode]
        for name, par in inspect.signature(cls.__init__).parameters.items()
        if par.kind is par.POSITIONAL_OR_KEYWORD and name not in ("self", "profile", "mode")
    }
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ValueError(
            f"hal.mk2: unknown setting(s) {', '.join(unknown)} for mode {mode!r} (known: {', '.join(sorted(known))})"
        )
    return classes[mode][0](profile, mode=mode, **settings)
