"""Model files: load at start, poll their mtime off the hot path, swap in new models.

A file is "changed" when its (mtime_ns, size, inode) differs from the last one
seen; a model that fails a quality gate (softhand.force_models.check_gates: R², samples,
residual, internal-force bound) is refused like a bad file, with the gate named; `save_model` writes through os.replace, so a new calibration always shows
up as a new inode even within one mtime tick. A bad file is reported (error
string, log line, counter) and the model in use is kept; a file that disappears
also keeps the model in use (restart the service to run without it).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from softhand.contract import CalibrationModel
from softhand.fitting import ModelFileError, load_model
from softhand.force_models import Gates, ModelRejected, require_gates

log = logging.getLogger("force-estimator")


@dataclass
class ModelSlot:
    finger: int
    path: Path
    model: CalibrationModel | None = None
    stamp: tuple | None = None  # (mtime_ns, size, ino) of the last file looked at
    error: str = ""
    file_state: str = "missing"  # missing | ok | bad | gone (deleted after a model was loaded)
    loads: int = 0
    errors: int = 0
    rejected: int = 0  # of the errors, models refused by a quality gate


class ModelWatcher:
    def __init__(self, paths: dict[int, Path], on_model: Callable[[int, CalibrationModel], None],
                 gates: Gates | None = None):
        self.slots = {i: ModelSlot(i, Path(p)) for i, p in paths.items()}
        self.on_model = on_model
        self.gates = gates

    def poll(self) -> list[int]:
        """Check every file once; returns the fingers whose model changed."""
        changed = []
        for slot in self.slots.values():
            if self._poll_one(slot):
                changed.append(slot.finger)
        return changed

    def _poll_one(self, slot: ModelSlot) -> bool:
        try:
            st = os.stat(slot.path)
        except FileNotFoundError:
            if slot.stamp is not None or slot.file_state == "ok":
                slot.stamp = None
                if slot.model is not None:
                    slot.file_state = "gone"
                    log.warning("finger %d: model file %s disappeared; keeping the model in use (degree %d)",
                                slot.finger, slot.path, slot.model.degree)
                else:
                    slot.file_state = "missing"
            return False
        except OSError as e:
            self._bad(slot, f"{slot.path}: cannot stat: {e}")
            return False
        stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        if stamp == slot.stamp:
            return False
        slot.stamp = stamp
        try:
            model = load_model(slot.path, finger=slot.finger)
            if self.gates is not None:
                require_gates(model, self.gates, str(slot.path))
        except ModelRejected as e:
            slot.rejected += 1
            self._bad(slot, str(e))
            return False
        except ModelFileError as e:
            self._bad(slot, str(e))
            return False
        slot.model = model
        slot.error = ""
        slot.file_state = "ok"
        slot.loads += 1
        self.on_model(slot.finger, model)
        log.info("finger %d: loaded internal-force model from %s: family %s, degree %d, R2 %.4f, n %d, "
                 "bend %.1f..%.1f deg (used once the finger is open and idle)", slot.finger, slot.path,
                 model.family_name, model.degree, model.r2, model.n, model.bend_min_deg, model.bend_max_deg)
        return True

    def _bad(self, slot: ModelSlot, msg: str) -> None:
        slot.error = msg
        slot.file_state = "bad"
        slot.errors += 1
        keep = f"keeping the previous model (degree {slot.model.degree})" if slot.model else "still no model (F_i = 0)"
        log.error("finger %d: bad model file: %s; %s", slot.finger, msg, keep)
