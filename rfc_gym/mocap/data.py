"""Where CMU motion-capture files live, and fetching the missing ones.

Files are addressed by their path relative to a *data root*, laid out as on the CMU site
(http://mocap.cs.cmu.edu/): ``subjects/SS/SS_TT.amc`` (motions, 120 Hz) and
``subjects/SS/SS.asf`` (skeletons). The roots are searched in this order (:func:`data_roots`):

1. the ``data_dir`` argument of the call, if given;
2. the folders in the environment variable ``RFC_GYM_DATA_DIR`` (several separated by
   ``os.pathsep``, i.e. ``:`` on Linux and macOS);
3. the per-user cache ``$XDG_CACHE_HOME/rfc_gym/cmu_mocap`` (``~/.cache/rfc_gym/cmu_mocap``
   when ``XDG_CACHE_HOME`` is unset), which is where downloads go (:func:`cache_root`).

A file found in none of them is downloaded from the CMU site into the cache unless downloads are
disabled (``RFC_GYM_OFFLINE=1`` or ``download=False``). The package itself ships no data.
"""

from __future__ import annotations

import hashlib
import http.client
import importlib
import os
import urllib.error
import urllib.request
from pathlib import Path, PurePosixPath

from rfc_gym._atomic import atomic_path
from rfc_gym.mocap.errors import DataNotFoundError

#: Environment variable with extra data roots (``os.pathsep`` separated).
DATA_DIR_ENV = "RFC_GYM_DATA_DIR"
#: Environment variable that disables downloads when set to 1 / true / yes / on.
OFFLINE_ENV = "RFC_GYM_OFFLINE"
#: Base URL of the CMU Graphics Lab Motion Capture Database; ``relpath`` is appended.
CMU_BASE_URL = "http://mocap.cs.cmu.edu/"
#: Seconds to wait for the CMU server (connect and each read) before giving up.
DOWNLOAD_TIMEOUT_S = 30.0
#: Chunk size for hashing and downloading, bytes.
_CHUNK_BYTES = 1 << 20
#: Values of OFFLINE_ENV that mean "offline".
_TRUE_STRINGS = frozenset({"1", "true", "yes", "on"})

#: ``None`` = download unless OFFLINE_ENV says offline; ``True``/``False`` = force.
DownloadPolicy = bool | None

#: Parser used to validate a downloaded file, by suffix: "module:function" (imported lazily so
#: that looking files up does not import the parsers).
_VALIDATORS: dict[str, str] = {
    ".asf": "rfc_gym.mocap.asf:read_asf",
    ".amc": "rfc_gym.mocap.amc:read_amc",
}


class DownloadError(OSError):
    """Downloading a CMU file failed, or what arrived is not a valid ASF/AMC file. Nothing was
    written to the destination."""


def cache_root() -> Path:
    """The per-user download cache: ``$XDG_CACHE_HOME/rfc_gym/cmu_mocap``.

    Per the XDG base-directory spec, an unset, empty or relative ``XDG_CACHE_HOME`` is ignored
    and ``~/.cache`` used instead.
    """
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "rfc_gym" / "cmu_mocap"


def data_roots(data_dir: str | os.PathLike | None = None) -> list[Path]:
    """Data roots in search order: ``data_dir``, then ``RFC_GYM_DATA_DIR``'s folders, then
    :func:`cache_root`. Duplicates are dropped (first occurrence kept); roots need not exist."""
    candidates: list[Path] = []
    if data_dir is not None:
        candidates.append(Path(data_dir).expanduser())
    for entry in os.environ.get(DATA_DIR_ENV, "").split(os.pathsep):
        if entry.strip():
            candidates.append(Path(entry.strip()).expanduser())
    candidates.append(cache_root())
    roots: list[Path] = []
    seen: set[Path] = set()
    for root in candidates:
        key = root.absolute()
        if key not in seen:
            seen.add(key)
            roots.append(key)
    return roots


def downloads_allowed(download: DownloadPolicy = None) -> bool:
    """Resolve a download policy: an explicit bool wins, else allowed unless ``RFC_GYM_OFFLINE``."""
    if download is not None:
        return bool(download)
    return os.environ.get(OFFLINE_ENV, "").strip().lower() not in _TRUE_STRINGS


def _check_relpath(relpath: str | os.PathLike) -> str:
    """Normalise ``relpath`` to a POSIX relative path; refuse absolute paths and ``..`` (the
    path is joined onto both a data root and the CMU URL)."""
    rel = PurePosixPath(os.fspath(relpath).replace("\\", "/"))
    if rel.is_absolute() or ".." in rel.parts or not rel.parts:
        raise ValueError(
            f"data file path {os.fspath(relpath)!r} must be relative to a data root, without "
            "'..' (e.g. 'subjects/90/90_02.amc')"
        )
    return rel.as_posix()


def find_local_file(relpath: str | os.PathLike, data_dir: str | os.PathLike | None = None) -> Path | None:
    """The first data root's copy of ``relpath``, or ``None`` if no root holds it. Never downloads."""
    rel = _check_relpath(relpath)
    for root in data_roots(data_dir):
        candidate = root / rel
        if candidate.is_file():
            return candidate
    return None


def sha256_file(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, as 64 lower-case hex digits."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_CHUNK_BYTES), b""):
            digest.update(chunk)
    return digest.hexdigest()


def validate_data_file(path: str | os.PathLike, kind: str | None = None) -> None:
    """Parse ``path`` with the ASF/AMC reader for its kind; raise if it is not a valid file.

    :param kind: ``".asf"`` or ``".amc"``; default: ``path``'s suffix (a temporary download
        file has none, so pass the destination's).
    :raises ValueError: unknown kind, or the parser's ``MocapFormatError``.
    """
    suffix = (kind or Path(path).suffix).lower()
    if suffix not in _VALIDATORS:
        raise ValueError(f"cannot validate {os.fspath(path)!r}: only {', '.join(_VALIDATORS)} files are known")
    module_name, func_name = _VALIDATORS[suffix].split(":")
    reader = getattr(importlib.import_module(module_name), func_name)
    result = reader(path)
    # A file cut at a frame boundary parses, but an AMC with no frame at all is never useful.
    if suffix == ".amc" and getattr(result, "num_frames", 1) < 1:
        raise ValueError(f"{os.fspath(path)}: the motion file holds no frames")


def download_data_file(
    relpath: str | os.PathLike,
    dest_root: str | os.PathLike | None = None,
    timeout: float = DOWNLOAD_TIMEOUT_S,
) -> Path:
    """Download ``CMU_BASE_URL + relpath`` to ``dest_root / relpath`` (default: :func:`cache_root`),
    validate it by parsing, and only then move it into place.

    The bytes go to a temporary file next to the destination (:func:`rfc_gym._atomic.atomic_path`),
    so neither an interrupted transfer nor a corrupt file (an HTML error page, a truncated body)
    ever appears under the destination name. Ignores ``RFC_GYM_OFFLINE``: this is the explicit
    download; :func:`find_data_file` applies the policy.

    :param timeout: seconds for the connection and each read.
    :returns: the destination path.
    :raises DownloadError: network / HTTP failure, short body, or a file that does not parse.
    """
    rel = _check_relpath(relpath)
    suffix = PurePosixPath(rel).suffix.lower()
    if suffix not in _VALIDATORS:
        raise ValueError(f"can only download .asf and .amc files, not {rel!r}")
    url = CMU_BASE_URL + rel
    dest = Path(dest_root).expanduser() if dest_root is not None else cache_root()
    dest = dest / rel
    try:
        with atomic_path(dest) as tmp:
            _fetch_url(url, tmp, timeout)
            try:
                validate_data_file(tmp, kind=suffix)
            except ImportError:
                raise  # a missing parser is a broken install, not a bad download
            except Exception as exc:
                # Mostly MocapFormatError; anything else a parser raises on junk is as fatal.
                raise DownloadError(f"downloaded {url} but it is not a valid {suffix} file: {exc}") from exc
    except DownloadError:
        raise
    except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:
        # URLError/HTTPError are OSErrors too; they name the HTTP status or network reason.
        raise DownloadError(f"could not download {url}: {exc}") from exc
    return dest


def _fetch_url(url: str, dest: Path, timeout: float) -> None:
    """Stream ``url`` into ``dest``; refuse a body shorter than its Content-Length."""
    with urllib.request.urlopen(url, timeout=timeout) as response:
        status = getattr(response, "status", 200)
        if status is not None and not 200 <= int(status) < 300:
            raise DownloadError(f"could not download {url}: HTTP status {status}")
        headers = getattr(response, "headers", None)
        expected = headers.get("Content-Length") if headers is not None else None
        received = 0
        with open(dest, "wb") as fh:
            while chunk := response.read(_CHUNK_BYTES):
                fh.write(chunk)
                received += len(chunk)
    if expected is not None and expected.isdigit() and int(expected) != received:
        raise DownloadError(f"could not download {url}: got {received} of {expected} bytes")
    if received == 0:
        raise DownloadError(f"could not download {url}: the server sent an empty file")


def _fetch_hint(rel: str) -> str:
    """The ``rfc-gym data fetch`` command that would provide ``rel``."""
    path = PurePosixPath(rel)
    if path.suffix == ".asf":
        return f"rfc-gym data fetch --skeleton {path.stem}"
    return f"rfc-gym data fetch {path.stem}"


def find_data_file(
    relpath: str | os.PathLike,
    data_dir: str | os.PathLike | None = None,
    download: DownloadPolicy = None,
) -> Path:
    """Locate a CMU file, downloading it into the cache when no data root holds it.

    :param relpath: path relative to a data root, e.g. ``"subjects/90/90_02.amc"``.
    :param data_dir: extra data root searched first (see :func:`data_roots`).
    :param download: ``None`` (default): download unless ``RFC_GYM_OFFLINE=1``; ``True``/``False``
        force it on or off.
    :returns: the file in the first root holding it, or the freshly downloaded cache copy.
    :raises DataNotFoundError: nowhere to be found and not downloadable; the message lists every
        path looked at, the download error, and how to fix it.
    """
    rel = _check_relpath(relpath)
    roots = data_roots(data_dir)
    found = find_local_file(rel, data_dir=data_dir)
    if found is not None:
        return found

    if downloads_allowed(download):
        try:
            return download_data_file(rel)
        except DownloadError as exc:
            download_note = f"Download failed: {exc}"
    elif download is False:
        download_note = "Downloading was disabled by the caller (download=False)."
    else:
        download_note = f"Downloading is disabled ({OFFLINE_ENV}={os.environ.get(OFFLINE_ENV)})."

    looked = "\n".join(f"  - {root / rel}" for root in roots)
    err = DataNotFoundError(
        f"CMU mocap file {rel!r} was not found. Looked in:\n{looked}\n{download_note}\n"
        f"To fix: set {DATA_DIR_ENV} to a folder holding {rel} (CMU layout subjects/SS/...), "
        f"pass data_dir=, or run `{_fetch_hint(rel)}` on a machine with internet access "
        f"(it downloads into {cache_root()})."
    )
    err.relpath = rel  # type: ignore[attr-defined]
    err.searched = [root / rel for root in roots]  # type: ignore[attr-defined]
    raise err
