"""CODE differential code bias (DCB) files: P1-C1 and P1-P2 satellite and station biases.

Format (CODE monthly and 30-day solutions, ftp.aiub.unibe.ch/CODE): a header naming the bias in
``DIFFERENTIAL (P1-C1) CODE BIASES FOR SATELLITES AND RECEIVERS:``, a ``***`` separator, then one record a
line: a satellite (``G01``, or `` 01`` in older GPS-only files; ``Rnn`` GLONASS) or a station (system letter,
four-character name, optional DOMES number), the bias and its rms in nanoseconds. The bias of kind X-Y is
the satellite's (or receiver's) delay of X minus that of Y: a C1 observation is made P1-like by adding the
P1-C1 bias, C1 + c B_P1C1 (Schaer, CODE DCB notes). Biases in metres are ns * c * 1e-9.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgnav.constants import SPEED_OF_LIGHT
from fgnav.errors import FgnavInputError
from fgnav.gnss.textfile import read_text_lines

_KIND = re.compile(r"DIFFERENTIAL \((P1-C1|P1-P2|P2-C2|C1-C2)\) CODE BIASES")
_SATELLITE = re.compile(r"^([GR ])(\d\d)$")


@dataclass(frozen=True)
class CodeBiases:
    """The biases of one DCB file.

    ``kind``: ``"P1-C1"`` or ``"P1-P2"`` (from the header); ``satellites``: ``"G01"``-style code -> (bias ns,
    rms ns); ``stations``: ``"G ABMF 97103M001"``-style key (system letter, name, DOMES) -> (bias ns, rms ns).
    """

    path: Path
    kind: str
    satellites: dict[str, tuple[float, float]]
    stations: dict[str, tuple[float, float]]

    def bias_ns(self, prn: int, system: str = "G") -> float:
        """Satellite bias (ns) of PRN ``prn``; NaN when the file has none."""
        value = self.satellites.get(f"{system}{int(prn):02d}")
        return float("nan") if value is None else value[0]

    def bias_m(self, prn: int, system: str = "G") -> float:
        """Satellite bias as a range (m): ns * c * 1e-9; NaN when the file has none."""
        return self.bias_ns(prn, system) * SPEED_OF_LIGHT * 1e-9

    def biases_m(self, prns: np.ndarray, system: str = "G") -> np.ndarray:
        """:meth:`bias_m` for an array of PRNs."""
        return np.array([self.bias_m(int(p), system) for p in np.ravel(prns)], dtype=np.float64)


def read_dcb(path: str | Path) -> CodeBiases:
    """Read a CODE DCB file (plain or gzip); FgnavInputError naming file and line for what does not parse."""
    path = Path(path)
    lines = read_text_lines(path, "DCB file")
    kind = None
    start = None
    for i, line in enumerate(lines):
        match = _KIND.search(line)
        if match and kind is None:
            kind = match.group(1)
        if kind is not None and line.startswith("***"):
            start = i + 1
            break
    if kind is None or start is None:
        raise FgnavInputError(f"{path}: line 1: not a CODE DCB file (no 'DIFFERENTIAL (..) CODE BIASES' "
                              f"header followed by a '***' line)")
    satellites: dict[str, tuple[float, float]] = {}
    stations: dict[str, tuple[float, float]] = {}
    for i in range(start, len(lines)):
        line = lines[i]
        if not line.strip():
            continue
        name = line[:26].rstrip()
        try:
            value, rms = float(line[26:38]), float(line[38:50])
        except ValueError as exc:
            raise FgnavInputError(f"{path}: line {i + 1}: field bias/rms: bad value {line.strip()!r}") from exc
        sat = _SATELLITE.match(name)
        if sat:
            satellites[f"{sat.group(1).replace(' ', 'G')}{sat.group(2)}"] = (value, rms)
        elif name.strip():
            stations[" ".join(name.split())] = (value, rms)
        else:
            raise FgnavInputError(f"{path}: line {i + 1}: field PRN / STATION NAME: empty")
    return CodeBiases(path=path, kind=kind, satellites=satellites, stations=stations)
