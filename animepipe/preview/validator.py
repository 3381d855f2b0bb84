"""The Khronos glTF validator (npm ``gltf-validator``, installed into ``web/`` by ``make web``).

:func:`validate_gltf` runs ``web/validate.mjs`` with Node.js on one file and returns the
validator's report; it is a development check (tests, ``animepipe bench render``), not a stage.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

from animepipe.errors import InputError

#: The checkout's web/ folder (package.json, lockfile, validate.mjs); ``ANIMEPIPE_WEB`` names another.
WEB = Path(os.environ.get("ANIMEPIPE_WEB") or Path(__file__).resolve().parents[2] / "web")


def validator_missing() -> str | None:
    """Why the validator cannot run here (None when it can)."""
    if shutil.which("node") is None:
        return "node not found (Debian package nodejs)"
    if not (WEB / "node_modules" / "gltf-validator" / "package.json").is_file():
        return f"gltf-validator not installed in {WEB} (make web)"
    return None


def validate_gltf(path: str | os.PathLike, *, timeout_s: float = 120.0) -> dict:
    """Validate a glTF file with the Khronos validator.

    Parameters
    ----------
    path : path-like
        A ``.glb`` or ``.gltf``.
    timeout_s : float
        Limit for the validator's run, s.

    Returns
    -------
    dict
        ``errors``, ``warnings``, ``infos``, ``hints`` (counts), ``messages`` (the validator's
        issue list: code, message, severity 0-3, pointer), ``info`` (its summary of the asset:
        vertex and triangle counts, animation count, ...) and ``validator`` (its version).

    Raises
    ------
    InputError
        The file is missing, or the validator is not installed (:func:`validator_missing`).
    """
    if not Path(path).is_file():
        raise InputError(path, "no such glTF file")
    why = validator_missing()
    if why:
        raise InputError(None, f"cannot run the glTF validator: {why}")
    r = subprocess.run(
        ["node", str(WEB / "validate.mjs"), os.fspath(path)],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    if r.returncode != 0:
        raise InputError(path, f"glTF validator failed: {r.stderr.strip().splitlines()[-1:]}")
    report = json.loads(r.stdout)
    issues = report["issues"]
    return {
        "errors": int(issues["numErrors"]),
        "warnings": int(issues["numWarnings"]),
        "infos": int(issues["numInfos"]),
        "hints": int(issues["numHints"]),
        "messages": issues["messages"],
        "info": report.get("info", {}),
        "validator": report.get("validatorVersion"),
    }
