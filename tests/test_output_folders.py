"""``--out`` folders: an existing file where a folder should go is one clear error naming it."""

from __future__ import annotations

import pytest

from hdt_service.data.outputs import OutputFolderError, output_folder
from hdt_service.eval.h36m import ActionScore, EvalResult
from hdt_service.eval.report import write_report


def test_a_missing_folder_is_created_with_its_parents(tmp_path) -> None:
    assert output_folder(tmp_path / "a" / "b").is_dir()


def test_an_existing_folder_is_fine(tmp_path) -> None:
    assert output_folder(tmp_path) == tmp_path


def test_an_existing_file_is_an_error_naming_it(tmp_path) -> None:
    (tmp_path / "data.npz").write_bytes(b"x")
    with pytest.raises(OutputFolderError, match=r"data\.npz: is an existing file, not a folder"):
        output_folder(tmp_path / "data.npz")


def test_a_file_among_the_parents_is_an_error_naming_it(tmp_path) -> None:
    (tmp_path / "f").write_bytes(b"x")
    with pytest.raises(OutputFolderError, match=r"f/sub: cannot create the folder, .*f is a file"):
        output_folder(tmp_path / "f" / "sub")


def test_an_eval_report_into_a_file_is_an_output_folder_error(tmp_path) -> None:
    (tmp_path / "out").write_bytes(b"keep me")
    result = EvalResult({"Walk": ActionScore(1.0, 1.0, 1.0, 1.0, 3)},
                        {"p1_mm": 1.0, "p2_mm": 1.0, "n_mpjpe_mm": 1.0, "mpjve_mm": 1.0})
    with pytest.raises(OutputFolderError, match="is an existing file"):
        write_report(result, tmp_path / "out")
    assert (tmp_path / "out").read_bytes() == b"keep me"


def test_synthetic_data_into_a_file_is_an_output_folder_error(tmp_path) -> None:
    from hdt_service.data.synth import synthesize

    (tmp_path / "out").write_bytes(b"keep me")
    result = synthesize(subjects=["S1"], seed=0, seconds_per_action=0.2, actions=["Walk"], takes=1)
    with pytest.raises(OutputFolderError, match="is an existing file"):
        result.write(tmp_path / "out", preview=False)
    assert (tmp_path / "out").read_bytes() == b"keep me"
