"""Input files never run code: npz files through the restricted unpickler, checkpoints with weights_only."""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from hdt_service.data.h36m import H36MFormatError, load_2d, load_3d
from hdt_service.data.npz import NpzError, open_npz
from hdt_service.sim.human.errors import HumanModelError
from hdt_service.sim.human.hmm import WorkerHMM


class RunsShell:
    """Unpickling this runs ``touch marker`` (what a crafted file would do with worse commands)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _obj(d) -> np.ndarray:
    a = np.empty((), dtype=object)
    a[()] = d
    return a


def _clip() -> np.ndarray:
    return np.random.default_rng(0).normal(size=(4, 17, 3)).astype(np.float32)


@pytest.fixture
def marker(tmp_path: Path) -> Path:
    return tmp_path / "code_ran"


@pytest.fixture
def bare_pickle(tmp_path: Path, marker: Path) -> Path:
    path = tmp_path / "bare.npz"
    path.write_bytes(pickle.dumps(RunsShell(marker)))
    return path


@pytest.fixture
def crafted_npz(tmp_path: Path, marker: Path) -> Path:
    path = tmp_path / "crafted.npz"
    np.savez(path, positions_3d=_obj({"S9": {"Walking": RunsShell(marker)}}))
    return path


def test_the_crafted_npz_does_run_code_under_plain_np_load(crafted_npz: Path, marker: Path) -> None:
    with np.load(crafted_npz, allow_pickle=True) as z:
        z["positions_3d"]
    assert marker.exists()  # the control: the file is really hostile


def test_a_bare_pickle_renamed_npz_is_refused_by_its_header(bare_pickle: Path, marker: Path) -> None:
    with pytest.raises(H36MFormatError, match=r"bare\.npz: not a readable npz file \(no zip header"):
        load_3d(bare_pickle)
    assert not marker.exists()


def test_an_object_array_naming_os_system_is_refused(crafted_npz: Path, marker: Path) -> None:
    with pytest.raises(H36MFormatError, match=r"crafted\.npz: refused to unpickle posix\.system in 'positions_3d'"):
        load_3d(crafted_npz)
    assert not marker.exists()


def test_a_crafted_2d_file_is_refused(tmp_path: Path, marker: Path) -> None:
    path = tmp_path / "d2.npz"
    np.savez(path, positions_2d=_obj({"S9": {"Walking": [np.zeros((3, 17, 2))]}}),
             metadata=_obj({"layout_name": RunsShell(marker)}))
    with pytest.raises(H36MFormatError, match="refused to unpickle"):
        load_2d(path)
    assert not marker.exists()


def test_the_worker_hmm_loader_refuses_a_bare_pickle(bare_pickle: Path, marker: Path) -> None:
    with pytest.raises(HumanModelError, match=r"bare\.npz"):
        WorkerHMM.load(bare_pickle)
    assert not marker.exists()


def test_videopose3d_style_dicts_of_arrays_lists_strings_and_numbers_load(tmp_path: Path) -> None:
    meta = {"layout_name": "h36m", "num_joints": np.int64(17), "keypoints_symmetry": [[4, 5, 6], [1, 2, 3]],
            "scale": np.float32(1.5), "tags": ("a", 1, 2.0, 3j, True, None, b"x")}
    np.savez(tmp_path / "d.npz", positions_2d=_obj({"S1": {"Walk 1": [np.zeros((3, 17, 2), np.float32)] * 2}}),
             metadata=_obj(meta), plain=np.arange(5))
    with open_npz(tmp_path / "d.npz") as z:
        assert sorted(z.files) == ["metadata", "plain", "positions_2d"]
        assert z["metadata"].item() == meta
        assert z["positions_2d"].item()["S1"]["Walk 1"][1].shape == (3, 17, 2)
        np.testing.assert_array_equal(z["plain"], np.arange(5))


def test_a_protocol_2_pickle_as_numpy_1_and_python_2_wrote_it_loads(tmp_path: Path) -> None:
    value = _obj({"S1": {"Walking": _clip()}})
    path = tmp_path / "old.npz"
    with zipfile.ZipFile(path, "w") as zf, zf.open("positions_3d.npy", "w") as f:
        np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(value))
        pickle.dump(value, f, protocol=2)  # bytes as _codecs.encode(..., "latin1")
    np.testing.assert_array_equal(load_3d(path)["S1"]["Walking"], _clip())


def test_codecs_encode_admits_latin1_only(tmp_path: Path) -> None:
    path = tmp_path / "codec.npz"
    with zipfile.ZipFile(path, "w") as zf, zf.open("x.npy", "w") as f:
        value = _obj(None)
        np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(value))
        f.write(b"\x80\x02c_codecs\nencode\nX\x01\x00\x00\x00aX\x04\x00\x00\x00zlib\x86R.")
    with open_npz(path) as z, pytest.raises(NpzError, match=r"_codecs\.encode with encoding 'zlib'"):
        z["x"]


def test_a_truncated_object_array_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "cut.npz"
    np.savez(tmp_path / "full.npz", positions_3d=_obj({"S1": {"Walking": _clip()}}))
    with zipfile.ZipFile(tmp_path / "full.npz") as src, zipfile.ZipFile(path, "w") as dst:
        dst.writestr("positions_3d.npy", src.read("positions_3d.npy")[:200])
    with pytest.raises(H36MFormatError, match=r"cut\.npz: array 'positions_3d' is not readable"):
        load_3d(path)


# ----------------------------------------------------------- checkpoints --


def test_a_checkpoint_holding_a_crafted_pickle_is_refused(tmp_path: Path, marker: Path) -> None:
    import torch

    from hdt_service.perception.lifter.lifter import Lifter, LifterError

    torch.save({"format": "hdt.lifter/1", "meta": RunsShell(marker)}, tmp_path / "m.pt")
    refused = r"m\.pt: not a readable torch checkpoint \(refused to unpickle posix\.system"
    with pytest.raises(LifterError, match=refused):
        Lifter.load(tmp_path / "m.pt")
    assert not marker.exists()


def test_a_bare_pickle_renamed_pt_is_refused(tmp_path: Path, bare_pickle: Path, marker: Path) -> None:
    from hdt_service.perception.lifter.lifter import Lifter, LifterError

    with pytest.raises(LifterError, match=r"bare\.npz: not a readable torch checkpoint"):
        Lifter.load(bare_pickle)
    assert not marker.exists()


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).parents[1] / "models").glob("*.pt")))
def test_every_shipped_checkpoint_loads_with_weights_only(name: str) -> None:
    from hdt_service.perception.lifter.lifter import Lifter

    lf = Lifter.load(Path(__file__).parents[1] / "models" / name)
    assert lf.num_params() > 0 and isinstance(lf.meta, dict)


def test_the_shipped_worker_hmm_loads() -> None:
    hmm = WorkerHMM.load(Path(__file__).parents[1] / "models" / "worker_hmm" / "hrc_worker_hmm.npz")
    assert hmm.means.shape[1] == 6
