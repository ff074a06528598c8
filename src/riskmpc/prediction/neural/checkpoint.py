"""Checkpoints of trained trajectory models: weights plus plain metadata, loadable with
``torch.load(path, weights_only=True)`` (no pickled code).

Layout of the saved dict::

    {"format": "riskmpc-trajectory-model", "format_version": 1,
     "state_dict": {name: tensor},
     "metadata": {"model": model.config(), "dt": s, "obs_length": h, "pred_length": N_p,
                  "normalisation": {...}, "calibration": {"level": .95, "scales": [N_p floats], ...},
                  "training": {"data": [...], "validation": [...], ...}, "versions": {...}}}
"""

from __future__ import annotations

import math
import platform
from pathlib import Path
from typing import Any

import numpy as np
import torch

from riskmpc.prediction.neural.models import AnyModel, EnsembleModel, TrajectoryModel, build_model

__all__ = ["FORMAT", "FORMAT_VERSION", "load_checkpoint", "save_checkpoint", "versions"]

FORMAT = "riskmpc-trajectory-model"
FORMAT_VERSION = 1


def versions() -> dict[str, str]:
    """Versions of the software that produced a checkpoint."""
    try:
        from importlib.metadata import version

        riskmpc_version = version("riskmpc")
    except Exception:  # pragma: no cover - not installed
        riskmpc_version = "unknown"
    return {
        "riskmpc": riskmpc_version,
        "torch": str(torch.__version__),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _plain(value: Any, where: str) -> Any:
    """Check that metadata is plain data (str, int, float, bool, None, lists and str-keyed dicts)."""
    if value is None:
        return None
    if isinstance(value, str):
        return str(value)  # plain str, not a subclass such as torch's TorchVersion
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, list | tuple | np.ndarray):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"checkpoint metadata keys must be strings, got {k!r} in {where}")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    raise ValueError(f"checkpoint metadata must be plain data, got {type(value).__name__} at {where}")


def save_checkpoint(path: str | Path, model: AnyModel, metadata: dict[str, Any]) -> Path:
    """Write weights and metadata to ``path`` (parent folders are created). ``metadata`` needs at least
    "dt"; "model", "obs_length", "pred_length" and "versions" are filled in from the model."""
    p = Path(path)
    if not isinstance(model, TrajectoryModel | EnsembleModel):
        raise ValueError(f"model must be a TrajectoryModel or EnsembleModel, got {type(model).__name__}")
    meta = _plain(dict(metadata), "metadata")
    if "dt" not in meta or not (isinstance(meta["dt"], float | int) and meta["dt"] > 0):
        raise ValueError(f"checkpoint metadata needs a positive 'dt' (s), got {meta.get('dt')!r}")
    meta["model"] = model.config()
    meta["obs_length"] = model.obs_length
    meta["pred_length"] = model.pred_length
    meta.setdefault("versions", versions())
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    p.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "format_version": FORMAT_VERSION, "state_dict": state, "metadata": meta}, p)
    return p


def load_checkpoint(path: str | Path) -> tuple[AnyModel, dict[str, Any]]:
    """Load a checkpoint written by ``save_checkpoint``: the model (in eval mode) and its metadata.

    A missing file raises ``FileNotFoundError``; anything that is not a valid checkpoint of this format
    raises ``ValueError`` naming the file and the reason."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"model checkpoint not found: {p}")
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds (pickle, zip, runtime) for a foreign file
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{p} is not a valid riskmpc model checkpoint (torch.load failed: {reason})") from None

    def bad(reason: str) -> ValueError:
        return ValueError(f"{p} is not a valid riskmpc model checkpoint: {reason}")

    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise bad(f"expected a dict with format={FORMAT!r}")
    if blob.get("format_version") != FORMAT_VERSION:
        raise bad(f"unsupported format_version {blob.get('format_version')!r} (this version reads {FORMAT_VERSION})")
    meta = blob.get("metadata")
    state = blob.get("state_dict")
    if not isinstance(meta, dict) or not isinstance(state, dict):
        raise bad("missing 'metadata' or 'state_dict'")
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise bad("state_dict must hold tensors only")
    dt = meta.get("dt")
    if not (isinstance(dt, float | int) and math.isfinite(dt) and dt > 0):
        raise bad(f"metadata 'dt' must be a positive number, got {dt!r}")
    cfg = meta.get("model")
    if not isinstance(cfg, dict):
        raise bad("metadata lacks the 'model' configuration")
    try:
        model = build_model(cfg)
        model.load_state_dict(state, strict=True)
    except (ValueError, TypeError, RuntimeError) as exc:
        reason = str(exc).strip().splitlines()[0]
        raise bad(f"weights do not match the architecture ({reason})") from None
    cal = meta.get("calibration")
    if cal is not None:
        scales = cal.get("scales") if isinstance(cal, dict) else None
        if (
            not isinstance(scales, list)
            or len(scales) != model.pred_length
            or not all(isinstance(s, float | int) and math.isfinite(s) and s > 0 for s in scales)
        ):
            raise bad(f"calibration scales must be {model.pred_length} positive numbers, got {scales!r}")
    model.eval()
    return model, meta
