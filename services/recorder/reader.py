"""Read a softhand recording back into Python (tests, replay, plotting).

`read_recording(path)` -> `{entity_path: {column: values}}` where entity paths
have no leading slash (`finger/1/force/contact`), `time` and `seq` are int64
nanoseconds / sequence numbers, Scalars come back as `scalars` (float64), the
raw `board/sensors` fields as `SensorFrame:<field>` (int64, `(n, 3)` for the ADC
arrays) and TextLog entries as `text` / `level` lists of str. Rows are in the
order they were logged (sorted by Rerun's row id, which increases with logging
time), so a recording compacted by `rerun rrd optimize` reads back the same.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from softhand.contract import SensorFrame

from .streams import RAW_PREFIX, RAW_SENSORS, SENSOR_FIELDS

ROW_ID = "rerun.controls.RowId"


def _column(arr) -> tuple[object, bool]:
    """One Arrow column -> numpy (or list of str); list columns of equal length are unwrapped."""
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    t = arr.type
    if pa.types.is_timestamp(t) or pa.types.is_duration(t):
        return np.asarray(arr.cast(pa.int64()).to_numpy(zero_copy_only=False), dtype=np.int64), True
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        vt = t.value_type
        if pa.types.is_list(t) or pa.types.is_large_list(t):
            lens = np.diff(np.asarray(arr.offsets.to_numpy(zero_copy_only=False)))
        else:
            lens = np.full(len(arr), t.list_size)
        if arr.null_count == 0 and len(lens) and np.all(lens == lens[0]) and (
                pa.types.is_integer(vt) or pa.types.is_floating(vt) or pa.types.is_boolean(vt)):
            flat = arr.flatten().to_numpy(zero_copy_only=False)
            k = int(lens[0])
            return (flat if k == 1 else flat.reshape(len(arr), k)), True
        if pa.types.is_string(vt) or pa.types.is_large_string(vt):
            vals = arr.to_pylist()
            if all(v is not None and len(v) == 1 for v in vals):
                return [v[0] for v in vals], False
            return vals, False
        return arr.to_pylist(), False
    if pa.types.is_integer(t) or pa.types.is_floating(t):
        return arr.to_numpy(zero_copy_only=False), True
    return arr.to_pylist(), False


SHORT = ("Scalars:", "TextLog:")


def _short(component: str) -> str:
    """`Scalars:scalars` -> `scalars`, `TextLog:text` -> `text`; other components keep their full name."""
    for p in SHORT:
        if component.startswith(p):
            return component[len(p):]
    return component


def read_recording(path: str | Path, entities: set[str] | None = None, text: bool = True) -> dict[str, dict]:
    """Every temporal entity of the first recording in `path` (static data and blueprints skipped)."""
    parts: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        rb = chunk.to_record_batch()
        ent = (rb.schema.metadata or {}).get(b"rerun:entity_path", b"").decode()
        ent = ent.lstrip("/")
        if ent.startswith("__") or (entities is not None and ent not in entities):
            continue
        kinds = [(f.metadata or {}).get(b"rerun:kind", b"").decode() for f in rb.schema]
        if "index" not in kinds:
            continue  # static (legend names, colours)
        cols = parts.setdefault(ent, {})
        n = rb.num_rows
        for fld, arr in zip(rb.schema, rb.columns):
            name = fld.name
            kind = (fld.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "control":
                if name == ROW_ID:
                    raw = np.frombuffer(arr.buffers()[1], dtype=">u8", count=2 * (len(arr) + arr.offset))
                    cols.setdefault("_row_id", []).append(raw.reshape(-1, 2)[arr.offset:])
                continue
            key = name if kind == "index" else _short((fld.metadata or {}).get(
                b"rerun:component", name.encode()).decode())
            if not text and key in ("text", "level"):
                continue
            vals, _ = _column(arr)
            lst = cols.setdefault(key, [])
            # a column missing from earlier chunks of this entity: pad is not supported, keep aligned
            lst.append(vals)
        cols.setdefault("_n", []).append(n)
    out: dict[str, dict] = {}
    for ent, cols in parts.items():
        total = sum(cols.pop("_n"))
        row_ids = cols.pop("_row_id", None)
        merged = {}
        for key, chunks in cols.items():
            if all(isinstance(c, np.ndarray) for c in chunks):
                v = np.concatenate(chunks) if len(chunks) > 1 else chunks[0]
            else:
                v = [x for c in chunks for x in (c.tolist() if isinstance(c, np.ndarray) else c)]
            if len(v) != total:
                raise ValueError(f"{path}: entity {ent} column {key} has {len(v)} rows, expected {total}")
            merged[key] = v
        if row_ids is not None:
            rid = np.concatenate(row_ids)
            order = np.lexsort((rid[:, 1], rid[:, 0]))
            if np.any(order != np.arange(len(order))):
                merged = {k: (v[order] if isinstance(v, np.ndarray) else [v[j] for j in order])
                          for k, v in merged.items()}
        out[ent] = merged
    return out


def sensor_frames(path: str | Path) -> list[SensorFrame]:
    """The recorded board/sensors frames, exactly as they were on the bus, in arrival order."""
    rec = read_recording(path, entities={RAW_SENSORS}).get(RAW_SENSORS)
    if not rec:
        return []
    missing = [f for f in SENSOR_FIELDS if RAW_PREFIX + f not in rec]
    if missing:
        raise ValueError(f"{path}: {RAW_SENSORS} lacks {missing}: not a softhand recording with raw frames")
    c = {f: rec[RAW_PREFIX + f] for f in SENSOR_FIELDS}
    ints = {f: np.asarray(c[f]).tolist() for f in SENSOR_FIELDS}  # numpy -> exact Python int/float
    return [SensorFrame(seq=ints["seq"][j], t_ns=ints["t_ns"][j], board_us=ints["board_us"][j],
                        flex_adc=ints["flex_adc"][j], fsr_adc=ints["fsr_adc"][j],
                        pressure_adc=ints["pressure_adc"][j], pressure_kpa=ints["pressure_kpa"][j])
            for j in range(len(ints["seq"]))]


def scalars(rec: dict, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(time_ns, values) of one Scalars entity of a `read_recording` result."""
    e = rec[entity]
    return e["time"], e["scalars"]
