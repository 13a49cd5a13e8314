"""EULUMDAT reader (nearfield.acquire.ies.read_ldt) and the suffix dispatch
read_photometric_file: symmetry indicators 0–4 unfolded, absolute intensities, one-line
refusals naming file and line; the independent reader pyldt unfolds the same files alike."""
from __future__ import annotations

import numpy as np
import pytest

from nearfield.acquire.ies import read_ies, read_ldt, read_photometric_file, write_ies
from nearfield.errors import FormatError

pyldt = pytest.importorskip("pyldt")

MC, NG, FLUX, CONV = 24, 19, 2500.0, 1.25
DC, DG = 360.0 / MC, 180.0 / (NG - 1)
#: line of the first C angle for one lamp set: 26 header lines, 6 lamp lines, 10 direct ratios
C_LINE = 43
G_LINE, I_LINE = C_LINE + MC, C_LINE + MC + NG


def pattern(isym: int):
    """cd/klm as a function of (C, γ) [deg] with exactly the symmetry ``isym`` states."""
    g = lambda gam: 300.0 * np.cos(np.radians(gam) / 2) ** 2 + 5.0     # noqa: E731
    if isym == 1:
        return lambda c, gam: g(gam) + 0.0 * c
    if isym == 2:        # I(C) = I(360° − C): even in C
        return lambda c, gam: g(gam) * (1.5 + np.cos(np.radians(c)) + 0.3 * np.cos(np.radians(2 * c)))
    if isym == 3:        # I(C) = I(180° − C): even in C − 90°
        return lambda c, gam: g(gam) * (1.5 + np.sin(np.radians(c)) + 0.3 * np.cos(np.radians(2 * c)))
    if isym == 4:        # both planes: even in C and in C − 90°
        return lambda c, gam: g(gam) * (1.5 + np.cos(np.radians(2 * c)))
    return lambda c, gam: g(gam) * (1.5 + np.cos(np.radians(c)) + 0.4 * np.sin(np.radians(c)))


def stored_planes(isym: int) -> np.ndarray:
    """C angles [deg] of the planes the file stores, in file order (EULUMDAT Mc1 … Mc2)."""
    k = np.arange(MC) * DC
    return {0: k, 1: k[:1], 2: k[:MC // 2 + 1], 4: k[:MC // 4 + 1],
            3: np.mod(270.0 + np.arange(MC // 2 + 1) * DC, 360.0)}[isym]


def ldt_text(isym: int, *, n_sets=1, overrides=None) -> str:
    """An EULUMDAT file written from the format's line list (independent of the exporter)."""
    f = pattern(isym)
    gam = np.arange(NG) * DG
    lines = ["test company", "1" if isym == 1 else "3", str(isym), str(MC), f"{DC:g}", str(NG), f"{DG:g}",
             "report 1", "luminaire", "L-1", "file", "2026-12-17 / tests",
             "600", "0", "40", "500", "0", "10", "12", "10", "12", "62.5", "80", f"{CONV:g}", "0",
             str(n_sets)]
    for k in range(n_sets):
        lines += ["2", f"lamp {k}", f"{FLUX / n_sets:g}", "3000K", "1B", "30"]
    lines += ["0.5"] * 10
    lines += [f"{c:g}" for c in np.arange(MC) * DC]
    lines += [f"{x:g}" for x in gam]
    for c in stored_planes(isym):
        lines += [f"{v:.6f}" for v in f(c, gam)]
    for n, text in (overrides or {}).items():
        lines[n - 1] = text
    return "\r\n".join(lines) + "\r\n"


@pytest.mark.parametrize("isym", [0, 1, 2, 3, 4])
def test_symmetries_unfolded(tmp_path, isym):
    path = tmp_path / f"sym{isym}.ldt"
    path.write_bytes(ldt_text(isym).encode("latin-1"))
    prof = read_ldt(path)
    want_sym = {0: "full", 1: "rotational", 2: "bilateral", 3: "bilateral-90", 4: "quadrant"}[isym]
    assert prof.symmetry == want_sym
    # every plane of the full circle: the profile's value at the node is the pattern's,
    # absolute (× flux / 1000 × conversion factor); 6-decimal text: 5e-7 cd/klm rounding
    c = np.arange(MC) * DC
    gam = np.arange(NG) * DG
    cc, gg = np.meshgrid(c, gam, indexing="ij")
    got = prof.intensity_vh(gg, cc)
    want = pattern(isym)(cc, gg) * FLUX / 1000.0 * CONV
    assert np.allclose(got, want, rtol=0, atol=5e-7 * FLUX / 1000 * CONV * 2)
    assert prof.rated_lumens == FLUX and prof.version == "EULUMDAT"
    assert prof.dims == (-0.5, -0.5, 0.012)          # circular luminous area Ø 500 mm
    assert prof.keywords["LUMINAIRE"] == "luminaire" and prof.input_watts == 30.0
    # the independent reader pyldt unfolds the same file to the same full matrix
    ref = np.array(pyldt.LdtReader.read(path).intensities) * FLUX / 1000.0 * CONV
    assert ref.shape == (MC, NG)
    assert np.allclose(ref, got, rtol=0, atol=1e-9)


def test_dispatch_and_lamp_sets(tmp_path):
    up = tmp_path / "A.LDT"
    up.write_bytes(ldt_text(2, n_sets=2).encode("latin-1"))
    prof = read_photometric_file(up)
    assert prof.rated_lumens == pytest.approx(FLUX)      # Σ of the two sets
    assert prof.keywords["LAMP"] == "lamp 0; lamp 1" and prof.input_watts == 60.0
    ies = tmp_path / "a.IES"
    write_ies(ies, prof)
    back = read_photometric_file(ies)
    assert np.array_equal(back.candela, prof.candela) and back.symmetry == "bilateral"
    assert np.array_equal(read_ies(ies).candela, back.candela)
    with pytest.raises(FormatError, match=r"a\.txt: unknown photometric file type '\.txt'"):
        read_photometric_file(tmp_path / "a.txt")


@pytest.mark.parametrize("edit, where, msg", [
    ({3: "7"}, "line 3", "Isym 7"),
    ({4: "x"}, "line 4", "expected a number"),
    ({4: "25"}, "line 4", "multiple of 2"),
    ({24: "0"}, "line 24", "conversion factor"),
    ({29: "-5"}, "line 29", "flux must be > 0"),
    ({G_LINE + 2: "30", G_LINE + 1: "40"}, f"line {G_LINE + 2}", "not greater"),
    ({I_LINE: "-1"}, f"line {I_LINE}", "negative intensity"),
    ({I_LINE + 1: "1e400"}, f"line {I_LINE + 1}", "non-finite"),
])
def test_malformed_refused(tmp_path, edit, where, msg):
    path = tmp_path / "bad.ldt"
    path.write_bytes(ldt_text(2, overrides=edit).encode("latin-1"))
    with pytest.raises(FormatError, match=msg) as e:
        read_ldt(path)
    text = str(e.value)
    assert text.startswith(f"{path}: {where}:") and "\n" not in text


def test_truncated_and_extra(tmp_path):
    good = ldt_text(4)
    lines = good.split("\r\n")[:-1]
    path = tmp_path / "t.ldt"
    path.write_text("\r\n".join(lines[:-3]) + "\r\n", encoding="latin-1")
    with pytest.raises(FormatError, match="truncated data: expected .* intensities"):
        read_ldt(path)
    path.write_text("\r\n".join(lines[:15]), encoding="latin-1")
    with pytest.raises(FormatError, match=r"line 16: truncated header"):
        read_ldt(path)
    path.write_text(good + "7\r\n", encoding="latin-1")
    with pytest.raises(FormatError, match=rf"line {len(lines) + 1}: unexpected value '7'"):
        read_ldt(path)
    # Isym 3 stores C270 … C90: a file whose listed C angles do not match is refused
    path.write_text(ldt_text(3, overrides={C_LINE + 3 * MC // 4: "265"}), encoding="latin-1")
    with pytest.raises(FormatError, match="Isym 3 stores the planes C270"):
        read_ldt(path)
    with pytest.raises(FormatError, match="file not found"):
        read_ldt(tmp_path / "none.ldt")
