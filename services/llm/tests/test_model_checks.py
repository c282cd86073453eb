"""The model service refuses a missing or corrupt model file and a missing engine, with
typed errors that say what to do; these checks need neither the engine nor the bus."""

from __future__ import annotations

import subprocess
import sys
import venv
from pathlib import Path

import pytest
from triplebus.services.llm import (
    EngineNotInstalled,
    ModelFileInvalid,
    ModelFileMissing,
    check_engine,
    read_gguf,
    resolve_model_file,
)

ROLE_CONFIG = Path(__file__).resolve().parents[3] / "deploy" / "configs" / "roles" / "llm.toml"


def test_no_model_file_configured() -> None:
    with pytest.raises(ModelFileMissing, match="no model file configured"):
        resolve_model_file("")


def test_a_path_that_does_not_exist(tmp_path: Path) -> None:
    with pytest.raises(ModelFileMissing, match="does not exist") as exc:
        resolve_model_file(str(tmp_path / "nope.gguf"))
    assert "Nothing is downloaded" in str(exc.value)


def test_a_package_that_is_not_installed() -> None:
    with pytest.raises(ModelFileMissing, match="no installed package provides"):
        resolve_model_file("pkg:no_such_model_pkg/model.gguf")
    with pytest.raises(ModelFileMissing, match="pkg:<module>/<file>"):
        resolve_model_file("pkg:only_a_module")


def test_a_file_that_is_not_gguf(tmp_path: Path) -> None:
    f = tmp_path / "model.gguf"
    f.write_bytes(b"PK\x03\x04 a zip archive, not a model" * 10)
    with pytest.raises(ModelFileInvalid, match="not the GGUF magic") as exc:
        read_gguf(f)
    assert exc.value.path == str(f)


def test_an_empty_file_and_a_cut_header(tmp_path: Path) -> None:
    f = tmp_path / "empty.gguf"
    f.write_bytes(b"")
    with pytest.raises(ModelFileInvalid, match="not the GGUF magic"):
        read_gguf(f)
    f.write_bytes(b"GGUF\x03\x00\x00\x00\x01")
    with pytest.raises(ModelFileInvalid, match="truncated"):
        read_gguf(f)
    f.write_bytes(b"GGUF\x09\x00\x00\x00" + bytes(16))
    with pytest.raises(ModelFileInvalid, match="GGUF version 9"):
        read_gguf(f)


@pytest.fixture(scope="module")
def bare_python(tmp_path_factory: pytest.TempPathFactory) -> str:
    """An interpreter of a fresh venv: no llama-cpp-python in it."""
    d = tmp_path_factory.mktemp("bare-venv")
    venv.EnvBuilder(with_pip=False).create(d)
    return str(d / "bin" / "python")


def test_missing_engine_names_the_extra_and_the_command(bare_python: str) -> None:
    with pytest.raises(EngineNotInstalled) as exc:
        check_engine(bare_python)
    msg = str(exc.value)
    assert "llama_cpp" in exc.value.missing[0]
    assert "uv sync --extra engine" in msg and "triplebus-llm[engine]" in msg
    assert "C++ compiler" in msg


def test_missing_interpreter(tmp_path: Path) -> None:
    with pytest.raises(EngineNotInstalled, match="does not exist"):
        check_engine(str(tmp_path / "python"))


@pytest.mark.slow
def test_the_process_exits_with_the_typed_error(tmp_path: Path, bare_python: str) -> None:
    """`triplebus-llm` itself: status 1 and one actionable line on stderr, no traceback."""

    def run(*sets: str) -> subprocess.CompletedProcess[str]:
        args = [sys.executable, "-m", "triplebus.services.llm", "--config", str(ROLE_CONFIG)]
        for s in ("node.bus.connect=[]", *sets):
            args += ["--set", s]
        return subprocess.run(args, capture_output=True, text=True, timeout=120)

    r = run()
    assert r.returncode == 1 and "no model file configured" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    bad = tmp_path / "bad.gguf"
    bad.write_bytes(b"not a model")
    r = run(f"model_file={bad}")
    assert r.returncode == 1 and "not the GGUF magic" in r.stderr, r.stderr
    good = tmp_path / "fake.gguf"  # a header with no tensors: valid as far as the check goes
    good.write_bytes(b"GGUF\x03\x00\x00\x00" + bytes(24))
    r = run(f"model_file={good}", f"python={bare_python}")
    assert r.returncode == 1 and "engine is not installed" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    r = run("model_file=x.gguf", "prot=1")
    assert r.returncode == 2 and "prot" in r.stderr
