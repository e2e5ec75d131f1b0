"""fbmm.files.atomic_write: the destination is either the old file or the whole new one, never a mix."""

import os
import stat

import numpy as np
import pytest

from fbmm import description, result
from fbmm.errors import ModelError, ParameterError, ResultFileError
from fbmm.files import atomic_write, check_size, output_file, output_folder


@pytest.mark.parametrize("data", [b"\x00\x01 bytes", "text é", lambda f: f.write(b"from a writer")])
def test_writes_the_contents_with_usual_permissions(tmp_path, data):
    out = atomic_write(tmp_path / "f.bin", data)
    expected = data if isinstance(data, bytes) else data.encode() if isinstance(data, str) else b"from a writer"
    assert out.read_bytes() == expected
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]  # no temporary file left


def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "result.npz"
    path.write_bytes(b"old contents")

    def half_then_fail(f):
        f.write(b"half of the new")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, half_then_fail)
    assert path.read_bytes() == b"old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.npz"]


def test_a_writer_gets_a_binary_file_numpy_can_write_to(tmp_path):
    arrays = {"t": np.linspace(0.0, 1.0, 5), "q": np.eye(3)}
    path = atomic_write(tmp_path / "a.npz", lambda f: np.savez_compressed(f, **arrays))
    with np.load(path) as npz:
        for key, value in arrays.items():
            np.testing.assert_array_equal(npz[key], value)


def test_output_folder_creates_the_folder_and_its_parents(tmp_path):
    folder = tmp_path / "a" / "b"
    assert output_folder(folder, "out") == folder and folder.is_dir()
    assert output_folder(folder, "out") == folder  # an existing folder is fine


def test_output_folder_only_checks_when_asked_not_to_create(tmp_path):
    folder = tmp_path / "a" / "b"
    assert output_folder(folder, "out", create=False) == folder
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("create", [True, False])
def test_output_folder_under_a_file_names_the_parameter_and_the_file(tmp_path, create):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ParameterError) as info:
        output_folder(tmp_path / "f" / "out", "--out", create=create)
    err = info.value
    assert err.name == "--out" and err.value == str(tmp_path / "f" / "out")
    assert str(err) == f"parameter '--out' = {str(tmp_path / 'f' / 'out')!r} cannot be written: " \
                       f"{str(tmp_path / 'f')!r} is not a folder"
    with pytest.raises(ParameterError, match="is not a folder"):  # the named folder itself a file
        output_folder(tmp_path / "f", "out_dir", create=create)


def test_output_file_names_the_file_not_its_folder(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ParameterError, match=r"parameter 'path' = '.*run\.npz' cannot be written"):
        output_file(tmp_path / "f" / "run.npz", "path")


def test_output_folder_without_write_permission(tmp_path, monkeypatch):
    # root may write anywhere, so the check is made to fail through os.access, which it consults
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    with pytest.raises(ParameterError, match="no permission to write in"):
        output_folder(tmp_path / "new", "out")
    assert not (tmp_path / "new").exists()


def test_output_folder_reports_what_the_system_refused(tmp_path, monkeypatch):
    def refuse(self, *args, **kwargs):
        raise OSError(30, "Read-only file system", str(self))

    monkeypatch.setattr(type(tmp_path), "mkdir", refuse)
    with pytest.raises(ParameterError, match=r"cannot be written: Read-only file system: '.*new'"):
        output_folder(tmp_path / "new", "out")


def test_check_size_refuses_only_a_file_above_the_limit_naming_the_constant(tmp_path):
    path = tmp_path / "mesh.stl"
    path.write_bytes(b"12345")
    check_size(path, 5, "LIMIT", "things", "mesh.stl", ModelError)  # at the limit: read
    with pytest.raises(ModelError, match=r"^mesh.stl has 5 bytes; fbmm reads things of at most 4 bytes \(LIMIT\)$"):
        check_size(path, 4, "LIMIT", "things", "mesh.stl", ModelError)


def test_a_mesh_and_a_result_s_metadata_are_bounded_by_their_own_constants(tmp_path, monkeypatch):
    mesh = tmp_path / "m.stl"
    mesh.write_bytes(b"solid x\nendsolid x\n")
    monkeypatch.setattr(description, "MAX_MESH_BYTES", 8)
    with pytest.raises(ModelError, match=r"^here: 'm.stl' has 19 bytes; .* mesh and texture files of at most 8 "
                                         r"bytes \(MAX_MESH_BYTES\)$"):
        description._read_limited(mesh, "here")
    (tmp_path / "r.npz").write_bytes(b"")
    (tmp_path / "r.json").write_text("{}")
    monkeypatch.setattr(result, "MAX_META_BYTES", 1)
    with pytest.raises(ResultFileError, match=r"^r.json has 2 bytes; .* result metadata of at most 1 bytes "
                                              r"\(MAX_META_BYTES\)$"):
        result.load_result(tmp_path / "r")
