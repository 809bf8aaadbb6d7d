"""Fields from data: a 2-D array of values on a regular grid over a rectangular domain.

A :class:`Field` is the true map of a world brought by the user. Orientation (the map orientation of
:mod:`~aippms_opt.problems.maps`): ``values[i, j]`` is the value at the i-th x and the j-th y grid
point, ``x_i = x_min + i (x_max - x_min) / (nx - 1)``, ``y_j = y_min + j (y_max - y_min) /
(ny - 1)``; x is the first coordinate, origin bottom-left. The value at any point of the domain is
the value of the nearest grid point (ties round up, as for the lattice maps).

Loaders: :func:`field_from_array`, :func:`load_field` (``.npy``, ``.npz``, ``.csv``, GeoTIFF
``.tif``/``.tiff`` through the optional ``tifffile``: ``pip install "aippms_opt[geotiff]"``) and
:meth:`Field.save` (``.npz`` with its bounds and source). Arrays stored as images (rows are y from
the top, columns are x: GeoTIFF, most raster files) are read with ``orientation="image"``.

The real terrain of the box: :func:`jacksboro_field`, the Jacksboro fault elevation model that
matplotlib ships (344 x 403 pixels, 3 arc-second SRTM, Tennessee).
"""

from __future__ import annotations

import csv
import functools
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, cast

import numpy as np

from aippms_opt.errors import ProblemError

from ._checks import check_float, check_int, frozen_array

__all__ = [
    "UNIT_BOUNDS",
    "MAX_FIELD_BYTES",
    "Bounds",
    "Field",
    "check_bounds",
    "field_from_array",
    "load_field",
    "jacksboro_field",
    "grid_indices",
    "domain_points",
    "domain_scale",
]

Bounds = tuple[tuple[float, float], tuple[float, float]]

#: The unit square, the default domain: ``((x_min, x_max), (y_min, y_max))``.
UNIT_BOUNDS: Bounds = ((0.0, 1.0), (0.0, 1.0))

_ORIENTATIONS = ("xy", "image")
_JACKSBORO = "jacksboro_fault_dem.npz"


def check_bounds(bounds: object) -> Bounds:
    """Return ``bounds`` as ``((x_min, x_max), (y_min, y_max))`` of finite floats with min < max.

    Accepted forms: ``((x_min, x_max), (y_min, y_max))``, the flat ``(x_min, x_max, y_min, y_max)``
    or the legacy square ``(lo, hi)`` (both axes).
    """
    try:
        arr = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(
            f"bounds must be ((x_min, x_max), (y_min, y_max)), got {bounds!r}."
        ) from exc
    if arr.shape == (2,):
        arr = np.array([arr, arr])
    elif arr.shape == (4,):
        arr = arr.reshape(2, 2)
    if arr.shape != (2, 2):
        raise ProblemError(
            f"bounds must be ((x_min, x_max), (y_min, y_max)) or x_min,x_max,y_min,y_max, got "
            f"{bounds!r}."
        )
    if not np.all(np.isfinite(arr)) or np.any(arr[:, 1] <= arr[:, 0]):
        raise ProblemError(
            f"bounds must be finite with x_min < x_max and y_min < y_max, got {arr.tolist()}; "
            "give the domain's lower and upper edge on each axis."
        )
    return ((float(arr[0, 0]), float(arr[0, 1])), (float(arr[1, 0]), float(arr[1, 1])))


def domain_scale(bounds: Bounds) -> float:
    """The longer side of the domain: 1 on the unit square. Length scales given "per domain"
    (the belief's and the evaluation's 0.1) are multiples of it."""
    (x0, x1), (y0, y1) = bounds
    return float(max(x1 - x0, y1 - y0))


def grid_indices(x: np.ndarray, shape: tuple[int, int], bounds: Bounds = UNIT_BOUNDS) -> np.ndarray:
    """Indices ``(i, j)`` of the grid points nearest to points ``x`` (``[..., 2]``).

    The grid has ``shape = (nx, ny)`` points spanning ``bounds``. Points outside the domain are
    clamped to it; ties round up (``i = floor(u (nx-1) + 0.5)`` with ``u`` the point's relative
    position, rounded to 9 decimals first, exactly the rule of
    :func:`~aippms_opt.problems.nearest_cells` on the unit square).
    """
    x = np.asarray(x, dtype=float)
    lo = np.array([bounds[0][0], bounds[1][0]])
    span = np.array([bounds[0][1] - bounds[0][0], bounds[1][1] - bounds[1][0]])
    top = np.array(shape, dtype=float) - 1
    if np.all(lo == 0.0) and np.all(span == 1.0):
        rel = np.clip(x, 0.0, 1.0)  # the unit square: bit-identical to the lattice rule
    else:
        rel = (np.clip(x, lo, lo + span) - lo) / span
    scaled = np.round(rel * top, 9)
    return np.clip(np.floor(scaled + 0.5), 0, top).astype(np.intp)


def domain_points(shape: tuple[int, int], bounds: Bounds = UNIT_BOUNDS) -> np.ndarray:
    """The ``nx x ny`` grid over ``bounds``: ``[nx*ny, 2]``, row ``i*ny + j`` is ``(x_i, y_j)``."""
    nx, ny = shape
    (x0, x1), (y0, y1) = bounds
    ax = x0 + (np.arange(nx) / (nx - 1)) * (x1 - x0)
    ay = y0 + (np.arange(ny) / (ny - 1)) * (y1 - y0)
    xx, yy = np.meshgrid(ax, ay, indexing="ij")
    return np.column_stack([xx.ravel(), yy.ravel()])


def _check_values(values: object, source: str) -> np.ndarray:
    where = f" (from {source})" if source else ""
    if isinstance(values, np.ndarray) and np.iscomplexobj(values):
        raise ProblemError(
            f"field values{where} are complex; give real values (e.g. the magnitude or real part)."
        )
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemError(
            f"field values{where} must be a rectangular 2-D array of numbers; the input is ragged "
            f"or not numeric ({exc}). Give every row the same number of values."
        ) from exc
    if arr.size == 0:
        raise ProblemError(f"field values{where} are empty (shape {arr.shape}); give a 2-D grid.")
    if arr.ndim != 2:
        raise ProblemError(
            f"field values{where} must be a 2-D grid [nx, ny], got {arr.ndim}-D shape {arr.shape}"
            "; select one band or layer first."
        )
    if min(arr.shape) < 2:
        raise ProblemError(
            f"field values{where} need at least 2 grid points on each axis, got shape {arr.shape}."
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise ProblemError(
            f"field values{where} must be finite: {int(bad.sum())} of {arr.size} values are NaN "
            f"or inf (the first at [{i}, {j}]); fill the gaps (e.g. with the nearest valid value) "
            "or crop them away."
        )
    return arr


@dataclass(frozen=True, eq=False)
class Field:
    """A true map brought from data: ``values [nx, ny]`` on a regular grid over ``bounds``.

    Parameters
    ----------
    values
        ``values[i, j]`` = value at the i-th x and j-th y grid point (finite, at least 2 x 2).
    bounds
        The domain ``((x_min, x_max), (y_min, y_max))`` the grid spans, edge points included
        (default the unit square).
    source
        Where the values came from (a file name, ``"array"``, ``"jacksboro"``); kept in the record.
    units
        What the values measure (``"m"``, ``"ppm"``; ``""``: not said); kept in the record as
        ``case["field_units"]`` and written on the pictures' colour bars.
    """

    values: np.ndarray
    bounds: Bounds = UNIT_BOUNDS
    source: str = "array"
    units: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "source", str(self.source))
        object.__setattr__(self, "units", str(self.units))
        object.__setattr__(self, "values", frozen_array(_check_values(self.values, self.source)))
        object.__setattr__(self, "bounds", check_bounds(self.bounds))

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.values.shape[0]), int(self.values.shape[1]))

    def points(self) -> np.ndarray:
        """The grid points ``[nx*ny, 2]``; ``values.ravel()`` lines up with them."""
        return domain_points(self.shape, self.bounds)

    def value_at(self, x: object) -> float | np.ndarray:
        """Value of the nearest grid point at ``x`` (``[2]`` -> float, ``[k, 2]`` -> ``[k]``)."""
        arr = np.asarray(x, dtype=float)
        if arr.ndim not in (1, 2) or arr.shape[-1] != 2 or not np.all(np.isfinite(arr)):
            raise ProblemError(f"x must be a finite point [2] or points [k, 2], got {arr.shape}.")
        idx = grid_indices(arr, self.shape, self.bounds)
        out = self.values[idx[..., 0], idx[..., 1]]
        return float(out) if arr.ndim == 1 else out

    def normalised(self, vmax: float = 0.9) -> Field:
        """The field rescaled affinely to ``[0, vmax]`` (a constant field becomes 0; the values
        are then in no unit)."""
        vmax = check_float("vmax", vmax, minimum=0.0, strict_min=True)
        lo, hi = float(self.values.min()), float(self.values.max())
        scaled = np.zeros(self.shape) if hi <= lo else (self.values - lo) / (hi - lo) * vmax
        return Field(scaled, self.bounds, self.source)

    def with_bounds(self, bounds: object) -> Field:
        """The same values over another domain."""
        return Field(self.values, check_bounds(bounds), self.source, self.units)

    def resampled(self, shape: tuple[int, int]) -> Field:
        """The field sampled (nearest grid point) on a ``shape`` grid over the same bounds."""
        nx, ny = (check_int("shape", int(v), minimum=2) for v in shape)
        values = np.reshape(self.value_at(domain_points((nx, ny), self.bounds)), (nx, ny))
        return Field(values, self.bounds, self.source, self.units)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary; :meth:`from_dict` inverts it."""
        out: dict[str, Any] = {
            "values": self.values.tolist(),
            "bounds": [list(b) for b in self.bounds],
            "source": self.source,
        }
        if self.units:
            out["units"] = self.units
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Field:
        try:
            return cls(
                data["values"],
                data.get("bounds", UNIT_BOUNDS),
                data.get("source", ""),
                data.get("units", ""),
            )
        except (KeyError, TypeError, AttributeError) as exc:
            raise ProblemError(f"malformed Field dictionary: {exc}.") from exc

    def save(self, path: str | Path) -> Path:
        """Write the field to ``path`` (``.npz``: ``values``, ``bounds``, ``source``, ``units``)."""
        path = Path(path)
        if path.suffix.lower() != ".npz":
            raise ProblemError(f"Field.save writes .npz files, got {path.name!r}.")
        np.savez(
            path,
            values=self.values,
            bounds=np.array(self.bounds),
            source=self.source,
            units=self.units,
        )
        return path

    def __repr__(self) -> str:
        (x0, x1), (y0, y1) = self.bounds
        return (
            f"Field(shape={self.shape}, bounds=(({x0:g}, {x1:g}), ({y0:g}, {y1:g})), "
            f"source={self.source!r}" + (f", units={self.units!r})" if self.units else ")")
        )


def _oriented(arr: np.ndarray, orientation: str) -> np.ndarray:
    if orientation not in _ORIENTATIONS:
        raise ProblemError(
            f"orientation must be one of {_ORIENTATIONS} ('xy': values[i, j] at the i-th x and "
            f"j-th y; 'image': rows are y from the top, columns are x), got {orientation!r}."
        )
    if orientation == "image" and arr.ndim == 2:
        return arr[::-1, :].T
    return arr


def field_from_array(
    values: object,
    bounds: object = UNIT_BOUNDS,
    *,
    source: str = "array",
    orientation: str = "xy",
    units: str = "",
) -> Field:
    """A :class:`Field` from an array ``[nx, ny]`` (``orientation="xy"``) or an image.

    Parameters
    ----------
    values
        The grid; a list of lists must be rectangular.
    bounds
        The domain ``((x_min, x_max), (y_min, y_max))`` (default the unit square).
    source
        Kept in the record.
    orientation
        ``"xy"``: ``values[i, j]`` at the i-th x, j-th y; ``"image"``: rows are y from the top
        (north up), columns x, as rasters store them.
    units
        What the values measure (e.g. ``"m"``); kept in the record, on the colour bars.
    """
    arr = _check_values(values, source)
    return Field(_oriented(arr, orientation), check_bounds(bounds), source, units)


#: The largest field file :func:`load_field` reads, and the largest array it decodes (1 GiB:
#: a 11585 x 11585 grid of float64). Larger maps: crop or resample them first.
MAX_FIELD_BYTES = 2**30


def _check_size(path: Path, nbytes: int, what: str = "") -> None:
    if nbytes > MAX_FIELD_BYTES:
        raise ProblemError(
            f"{path.name}{what} holds {nbytes} bytes, more than the {MAX_FIELD_BYTES} a field may "
            "have; crop or resample the map first."
        )


def _npz_string(data: Any, path: Path, name: str) -> str:  # data: an NpzFile
    """The one string stored under ``name`` in the ``.npz`` archive ``data`` of ``path``."""
    raw = _npz_member(data, path, name)
    if raw.dtype.kind not in "US" or raw.size != 1:
        raise ProblemError(
            f"the {name} of {path.name} is not one string (got {raw.dtype} of shape "
            f"{raw.shape}); store a single string (Field.save does)."
        )
    return str(raw.reshape(-1)[0])


def _read_csv(path: Path) -> np.ndarray:
    _check_size(path, path.stat().st_size)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            sample = fh.read(4096)
            fh.seek(0)
            delimiter = ";" if sample.count(";") > sample.count(",") else ","
            rows = [
                row for row in csv.reader(fh, delimiter=delimiter) if any(c.strip() for c in row)
            ]
    except UnicodeDecodeError as exc:
        raise ProblemError(
            f"{path} is not UTF-8 text (a byte 0x{exc.object[exc.start]:02x} at offset "
            f"{exc.start}); save the CSV as UTF-8 (plain numbers need no other encoding)."
        ) from None
    except csv.Error as exc:
        raise ProblemError(
            f"{path} is not a grid of numbers ({exc}); a field CSV holds one number per cell."
        ) from None
    if not rows:
        raise ProblemError(f"{path} holds no values; a field CSV is a grid of numbers.")
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        first = next(k for k, r in enumerate(rows) if len(r) != len(rows[0]))
        raise ProblemError(
            f"{path} is ragged: row 0 has {len(rows[0])} values but row {first} has "
            f"{len(rows[first])}; every row of the grid needs the same number of values."
        )
    try:
        return np.array([[float(c) for c in r] for r in rows])
    except ValueError as exc:
        raise ProblemError(
            f"{path} holds a value that is not a number ({exc}); a field CSV is a grid of numbers "
            "without a header."
        ) from exc


def _npy_header(fh: IO[bytes], path: Path, what: str) -> None:
    """Check the header of the ``.npy`` stream ``fh`` (rewound after): a plain numeric array of
    at most :data:`MAX_FIELD_BYTES`, before any of it is decoded."""
    start = fh.tell()
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
    except (ValueError, OSError, EOFError, SyntaxError, TypeError) as exc:
        raise ProblemError(
            f"cannot read {path.name}{what} as a numpy array ({exc}); save the field with np.save "
            "or np.savez."
        ) from None
    if dtype.hasobject:
        where = (
            f"the array{what.removeprefix(' (array').removesuffix(')')} of {path.name}"
            if what
            else f"{path.name} as a numpy array"
        )
        raise ProblemError(
            f"cannot read {where}: it is an object array (a pickle), which is not loaded; store "
            "it as a plain numeric (or string) array."
        )
    _check_size(path, math.prod(int(v) for v in shape) * dtype.itemsize, what)
    fh.seek(start)


def _np_load(path: Path) -> Any:  # an array or an NpzFile
    """``np.load`` without pickles, its failures as one clear error; the sizes are checked from
    the headers first (a zip bomb or a header claiming a huge array is refused unread)."""
    _check_size(path, path.stat().st_size)
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as zf:
                for info in zf.infolist():
                    what = f" (array {info.filename.removesuffix('.npy')!r})"
                    _check_size(path, info.file_size, what)
                    with zf.open(info) as member:
                        _npy_header(member, path, what)
        else:
            with path.open("rb") as fh:
                _npy_header(fh, path, "")
        return np.load(path, allow_pickle=False)
    except ProblemError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, NotImplementedError) as exc:
        raise ProblemError(
            f"cannot read {path.name} as a numpy array ({exc}); save the field with np.save or "
            "np.savez as a plain numeric array (object arrays and pickles are not loaded)."
        ) from None


def _npz_member(data: Any, path: Path, name: str) -> np.ndarray:  # data: an NpzFile
    try:
        return data[name]
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ProblemError(
            f"cannot read the array {name!r} of {path.name} ({exc}); store it as a plain numeric "
            "array."
        ) from None


def _geotiff_bounds(tif: object, shape: tuple[int, int]) -> Bounds | None:
    """Bounds from the GeoTIFF pixel-scale and tie-point tags of a page, if both are present."""
    try:
        tags = tif.tags  # type: ignore[attr-defined]
        scale = tags["ModelPixelScaleTag"].value
        tie = tags["ModelTiepointTag"].value
    except (KeyError, IndexError, AttributeError):
        return None
    rows, cols = shape
    sx, sy = float(scale[0]), float(scale[1])
    x0, y_top = float(tie[3]) - float(tie[0]) * sx, float(tie[4]) + float(tie[1]) * sy
    # grid points at the pixel centres
    return check_bounds(
        ((x0 + 0.5 * sx, x0 + (cols - 0.5) * sx), (y_top - (rows - 0.5) * sy, y_top - 0.5 * sy))
    )


def _read_tiff(
    tifffile: Any, path: Path, key: str | None
) -> tuple[np.ndarray, Bounds | None]:  # tifffile: the module
    """The pixels of one page of a TIFF and its geo bounds; several pages need ``key`` (the page
    index), a damaged file is one clear error."""
    _check_size(path, path.stat().st_size)
    try:
        with tifffile.TiffFile(path) as tif:
            pages = len(tif.pages)
            if pages == 0:
                raise ValueError("no readable page")
            if key is None and pages > 1:
                raise ProblemError(
                    f"{path} holds {pages} pages (bands or layers); choose one with key='PAGE' "
                    f"(--field-key PAGE, 0..{pages - 1})."
                )
            try:
                page_index = 0 if key is None else int(key)
            except ValueError:
                raise ProblemError(
                    f"the page of a TIFF is an index 0..{pages - 1}, got key={key!r}."
                ) from None
            if not 0 <= page_index < pages:
                raise ProblemError(f"{path} has pages 0..{pages - 1}, got page {page_index}.")
            page = tif.pages[page_index]
            _check_size(path, math.prod(page.shape) * page.dtype.itemsize)
            arr = page.asarray()
            if arr.ndim == 3 and arr.shape[-1] == 1:
                arr = arr[..., 0]
            bounds = _geotiff_bounds(page, arr.shape[:2]) if arr.ndim == 2 else None
    except ProblemError:
        raise
    except Exception as exc:  # noqa: BLE001 - tifffile raises many kinds for a damaged file
        raise ProblemError(
            f"cannot read {path.name} as a TIFF ({type(exc).__name__}: {exc}); the file is "
            "damaged or not a TIFF."
        ) from None
    return arr, bounds


def load_field(
    path: str | Path,
    *,
    key: str | None = None,
    bounds: object | None = None,
    orientation: str | None = None,
    units: str | None = None,
) -> Field:
    """Load a field from ``.npy``, ``.npz`` (array ``key``), ``.csv`` (a grid) or GeoTIFF.

    Parameters
    ----------
    path
        The file. ``.npz`` files written by :meth:`Field.save` carry their bounds and source.
    key
        The array of an ``.npz`` holding several (default: ``"values"`` or the only array); the
        page index of a TIFF with several pages (refused without one).
    bounds
        The domain; default the file's own (``Field.save``, GeoTIFF geo tags) or the unit square.
    orientation
        ``"xy"`` (default for npy/npz/csv) or ``"image"`` (default for GeoTIFF).
    units
        What the values measure (default: the ``units`` an ``.npz`` of :meth:`Field.save`
        carries, else not said).

    Raises
    ------
    ProblemError
        For a missing file, an unknown suffix, a missing ``key``, a ragged, empty, non-finite or
        non-2-D grid, a GeoTIFF without ``tifffile`` installed, a file that is damaged (a
        corrupt TIFF, a CSV that is not UTF-8 or has a cell over the CSV reader's limit), holds
        object arrays, or is (or claims to be) larger than :data:`MAX_FIELD_BYTES`.
    """
    path = Path(path)
    if not path.is_file():
        raise ProblemError(f"no field file at {path}; give the path of a .npy/.npz/.csv/.tif.")
    suffix = path.suffix.lower()
    source = path.name
    file_units = ""
    file_bounds: object | None = None
    default_orientation = "xy"
    if suffix == ".npy":
        arr = _np_load(path)
    elif suffix == ".npz":
        with _np_load(path) as data:
            names = list(data.keys())
            if key is None:
                key = "values" if "values" in names else (names[0] if len(names) == 1 else None)
            if key is None or key not in names:
                raise ProblemError(
                    f"{path} holds the arrays {names}; name the field's array with key=... "
                    "(--field-key on the command line)."
                )
            arr = _npz_member(data, path, key)
            if key == "values" and "bounds" in names:
                file_bounds = _npz_member(data, path, "bounds")
                if file_bounds.dtype.kind not in "biuf":
                    raise ProblemError(
                        f"the bounds of {path.name} are {file_bounds.dtype} values, not numbers; "
                        "store them as [[x_min, x_max], [y_min, y_max]] (Field.save does)."
                    )
            if "source" in names and key == "values":
                source = _npz_string(data, path, "source")
            if "units" in names and key == "values":
                file_units = _npz_string(data, path, "units")
    elif suffix == ".csv":
        arr = _read_csv(path)
    elif suffix in (".tif", ".tiff"):
        try:
            import tifffile
        except ImportError as exc:
            raise ProblemError(
                "reading GeoTIFF needs tifffile: pip install 'aippms_opt[geotiff]'."
            ) from exc
        arr, file_bounds = _read_tiff(tifffile, path, key)
        default_orientation = "image"
    else:
        raise ProblemError(
            f"unknown field file type {suffix!r} ({path.name}); use .npy, .npz, .csv or .tif."
        )
    chosen = bounds if bounds is not None else file_bounds
    return field_from_array(
        arr,
        UNIT_BOUNDS if chosen is None else chosen,
        source=source,
        orientation=orientation or default_orientation,
        units=file_units if units is None else units,
    )


def jacksboro_field(vmax: float = 0.9, bounds: object = UNIT_BOUNDS) -> Field:
    """The Jacksboro fault elevation model that matplotlib ships, normalised to ``[0, vmax]``.

    ``matplotlib.cbook.get_sample_data("jacksboro_fault_dem.npz")``: 344 x 403 pixels of 3
    arc-second (~90 m) SRTM elevation (236-1032 m) around the Jacksboro fault, Tennessee, stored
    north up. The field is in the map orientation (``[403, 344]``: x east, y north) on ``bounds``
    (default the unit square, so x and y are stretched to the square), rescaled affinely so the
    lowest point is 0 and the highest ``vmax`` (the GP family's range).
    """
    return field_from_array(
        _jacksboro_elevation(), bounds, source="jacksboro", orientation="image"
    ).normalised(vmax)


@functools.lru_cache(maxsize=1)
def _jacksboro_elevation() -> np.ndarray:
    from matplotlib import cbook

    with cast(Any, cbook.get_sample_data(_JACKSBORO)) as data:  # an NpzFile
        elevation = np.asarray(data["elevation"], dtype=float)
    elevation.setflags(write=False)
    return elevation


def jacksboro_window(
    n: int, rng: np.random.Generator, vmax: float = 0.9, fraction: float = 0.5
) -> np.ndarray:
    """One map of the "jacksboro" family: a random square window of the DEM on the ``n x n``
    lattice.

    The window's side is ``fraction`` of the DEM's shorter side (172 of 344 pixels by default); its
    corner is drawn uniformly from ``rng`` (two ``integers`` draws, x then y); the lattice points
    take the nearest pixel, and the map is rescaled to ``[0, vmax]`` like the GP family.

    Returns
    -------
    np.ndarray
        ``[n, n]`` in the map orientation.
    """
    n = check_int("n", n, minimum=2)
    fraction = check_float("fraction", fraction, minimum=0.0, maximum=1.0, strict_min=True)
    full = jacksboro_field(vmax=1.0).values  # [403, 344]
    side = max(2, int(math.floor(fraction * min(full.shape))))
    i0 = int(rng.integers(0, full.shape[0] - side + 1))
    j0 = int(rng.integers(0, full.shape[1] - side + 1))
    window = full[i0 : i0 + side, j0 : j0 + side]
    idx = grid_indices(domain_points((n, n)), window.shape)
    values = window[idx[:, 0], idx[:, 1]].reshape(n, n)
    return Field(values).normalised(vmax).values.copy()
