"""The restricted unpickler: plain data and arrays load; anything that could run code does not."""

from __future__ import annotations

import io
import os
import pickle
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.safe_pickle import safe_load, safe_loads


def _sample() -> dict:
    return {
        "joints": np.arange(2 * 21 * 3, dtype=np.float32).reshape(2, 21, 3),
        "pose": np.linspace(-1, 1, 45),
        "mask": np.array([True, False]),
        "ids": np.array([1, 2, 3], dtype=np.int16),
        "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
        "scalar": np.float64(1.5),
        "zero_d": np.array(3.0),
        "names": ["a", "b"],
        "nested": {"t": (1, 2.5, None, True), "s": {1, 2}, "f": frozenset({3})},
        "raw": b"\x00\xff",
        "ordered": OrderedDict(a=1),
        "big": 2**70,
        "complex": 1 + 2j,
    }


def _assert_same(a, b) -> None:
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


@pytest.mark.parametrize("protocol", [0, 2, 3, 4, 5])
def test_round_trip_of_plain_data_and_arrays(tmp_path, protocol):
    path = tmp_path / "data.pkl"
    path.write_bytes(pickle.dumps(_sample(), protocol=protocol))
    _assert_same(safe_load(path), _sample())
    _assert_same(safe_load(str(path)), _sample())
    with open(path, "rb") as file:
        _assert_same(safe_load(file), _sample())


def test_numpy_1_and_python_2_module_names_are_admitted():
    # Files written by numpy 1 name numpy.core, by Python 2 __builtin__ and copy_reg.
    data = pickle.dumps({"a": np.arange(4.0), "s": {1}}, protocol=2)
    old = data.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    assert b"__builtin__" in old and b"numpy.core.multiarray" in old
    out = safe_loads(old)
    np.testing.assert_array_equal(out["a"], np.arange(4.0))


def test_object_arrays_of_plain_values_load():
    arr = np.array(["x", 1, None], dtype=object)
    out = safe_loads(pickle.dumps(arr))
    assert out.dtype == object and list(out) == ["x", 1, None]


class _Marker:
    """Instances of arbitrary classes are refused even inside containers."""


def test_arbitrary_classes_are_refused(tmp_path):
    path = tmp_path / "obj.pkl"
    path.write_bytes(pickle.dumps({"a": [_Marker()]}))
    asked = r"it asks for tests\.pipeline\.core\.test_safe_pickle\._Marker"
    with pytest.raises(InputError, match=asked):
        safe_load(path)
    with pytest.raises(InputError, match="_Marker"):
        safe_loads(pickle.dumps(np.array([_Marker()], dtype=object)))


class _RunsCommand:
    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _Evaluates:
    def __reduce__(self):
        return (eval, ("__import__('os').getcwd()",))


class _Popen:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import subprocess

        return (subprocess.Popen, (["touch", str(self.marker)],))


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_hostile_pickle_is_refused_without_running(tmp_path, protocol):
    marker = tmp_path / "pwned"
    path = tmp_path / "hostile.pkl"
    path.write_bytes(pickle.dumps({"x": _RunsCommand(f"touch {marker}")}, protocol=protocol))
    with pytest.raises(InputError) as caught:
        safe_load(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: refusing to load this pickle: it asks for ")
    assert "system" in message and "\n" not in message
    assert not marker.exists()


def test_eval_subprocess_and_getattr_are_refused(tmp_path):
    marker = tmp_path / "pwned"
    with pytest.raises(InputError, match=r"builtins\.eval"):
        safe_loads(pickle.dumps(_Evaluates()))
    with pytest.raises(InputError, match=r"subprocess\.Popen"):
        safe_loads(pickle.dumps(_Popen(marker)))
    # A hand-written GLOBAL for builtins.getattr (the classic gadget) is refused too.
    gadget = b"cbuiltins\ngetattr\n(cbuiltins\ndict\nVget\ntR."
    with pytest.raises(InputError, match=r"builtins\.getattr"):
        safe_loads(gadget)
    assert not marker.exists()


def test_numpy_functions_other_than_the_reconstructors_are_refused():
    with pytest.raises(InputError, match=r"numpy\.load"):
        safe_loads(b"cnumpy\nload\n(Vx\ntR.")


def test_codecs_encode_admits_only_latin1():
    with pytest.raises(InputError, match="codec"):
        safe_loads(b"c_codecs\nencode\n(Vx\nVzlib\ntR.")


def test_truncated_pickle_is_bad_input_in_one_line(tmp_path):
    path = tmp_path / "cut.pkl"
    path.write_bytes(pickle.dumps(_sample(), protocol=4)[:-40])
    with pytest.raises(InputError) as caught:
        safe_load(path)
    assert str(caught.value).startswith(f"{path}: not a ")
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    "junk", [b"", b"not a pickle at all", b"\x80\x05\x95garbage", b"\x80\x02]q\x00(K\x01"]
)
def test_junk_is_bad_input(tmp_path, junk):
    path = tmp_path / "junk.pkl"
    path.write_bytes(junk)
    with pytest.raises(InputError) as caught:
        safe_load(path)
    assert caught.value.path == str(path)
    assert "\n" not in str(caught.value)


def test_missing_file_and_folder():
    with pytest.raises(InputError, match="no such file"):
        safe_load("/nonexistent/motion.pkl")
    with pytest.raises(InputError, match="folder"):
        safe_load(Path(__file__).parent)


def test_file_objects_without_a_name_report_no_path():
    with pytest.raises(InputError) as caught:
        safe_load(io.BytesIO(b"\x80\x04"))
    assert caught.value.path is None


class _StandIn:
    def __init__(self, *args):
        self.args = args


def test_allow_maps_a_global_to_a_stand_in():
    data = b"cmy.module\nThing\n(K\x01tR."
    with pytest.raises(InputError, match=r"my\.module\.Thing"):
        safe_loads(data)
    out = safe_loads(data, allow={("my.module", "Thing"): _StandIn})
    assert isinstance(out, _StandIn) and out.args == (1,)


@pytest.mark.parametrize(
    "blob",
    [
        b"cbuiltins\nbytearray\n(I2200000000\ntR.",  # 36 bytes asking for 2.2 GB
        b"cbuiltins\nbytes\n(I2200000000\ntR.",
        pickle.dumps(
            type(
                "Huge",
                (),
                {
                    "__reduce__": lambda self: (
                        np.empty(0).__reduce__()[0],
                        (np.ndarray, (10**10,), b"b"),
                    )
                },
            )(),
            protocol=2,
        ),
    ],
)
def test_a_small_pickle_cannot_ask_for_gigabytes(blob):
    import tracemalloc

    tracemalloc.start()
    try:
        with pytest.raises(InputError, match="more than a pickle of this size can hold"):
            safe_loads(blob, where="motion.pkl")
        assert tracemalloc.get_traced_memory()[1] < 50e6
    finally:
        tracemalloc.stop()


def test_arrays_as_large_as_their_file_still_load():
    array = np.arange(3_000_000, dtype=np.float32).reshape(1000, 3000)
    for protocol in (2, 4, 5):
        np.testing.assert_array_equal(safe_loads(pickle.dumps(array, protocol=protocol)), array)
