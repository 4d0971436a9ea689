"""The C model's Python formatting (fwmav_fmu/slaves/native/cmodel/pyformat.c) against Python.

pyformat.c is compiled alone into a shared library with the system C compiler and its three
writers driven with ctypes beside Python: fw_py_repr_double against repr(float) and
fw_py_format_g against format(x, '.<p>g') for random doubles (random bit patterns, every
magnitude, short decimals, the edges), fw_py_repr_str against repr(str) for random text of
every UTF-8 length, quotes and backslashes; equal as strings, also under a C locale whose
decimal point is ','. The messages of plant_core.c and laws.c built with it are compared with
Python's in tests/test_c_plant_equivalence.py and tests/test_c_laws_equivalence.py.
"""
import ctypes
import math
import os
import random
import shutil
import struct
import subprocess
import unicodedata
from pathlib import Path

import pytest

CMODEL = Path(__file__).resolve().parent.parent / "fwmav_fmu" / "slaves" / "native" / "cmodel"
PRECISIONS = (0, 1, 2, 3, 6, 10, 16, 17)
EDGES = [0.0, -0.0, 1e16, 9999999999999998.0, 1e-4, 9.9999e-5, 5e-324, -2.2250738585072014e-308,
         1.7976931348623157e308, 0.5, 2.5, 1e22, 123456.5, 999999.5, 0.1 + 0.2, 1 / 3, math.inf,
         -math.inf, math.nan, -math.nan]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    cc = next((shutil.which(n) for n in (os.environ.get("CC"), "cc", "gcc", "clang")
               if n and shutil.which(n)), None)
    if cc is None:
        pytest.skip("no C compiler (cc, gcc, clang or $CC) to build pyformat.c")
    so = tmp_path_factory.mktemp("pyformat") / "libpyformat.so"
    build = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c11", "-Wall", "-Wextra",
                            "-Werror", f"-I{CMODEL}", str(CMODEL / "pyformat.c"), "-o", str(so),
                            "-lm"], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    lib = ctypes.CDLL(str(so))
    out, size = ctypes.c_char_p, ctypes.c_size_t
    lib.fw_py_repr_double.argtypes = [ctypes.c_double, out, size]
    lib.fw_py_format_g.argtypes = [ctypes.c_double, ctypes.c_int, out, size]
    lib.fw_py_repr_str.argtypes = [ctypes.c_char_p, out, size]
    return lib


def _doubles(n):
    rng = random.Random(7)
    values = list(EDGES)
    values += [struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0] for _ in range(n)]
    values += [rng.uniform(-1, 1) * 10.0 ** rng.randint(-30, 30) for _ in range(n)]
    values += [round(rng.uniform(-1000, 1000), rng.randint(0, 6)) for _ in range(n)]
    return values


def _texts(n):
    rng = random.Random(11)
    texts = ["", "'", '"', "'\"", "it's", "a\\b", "\t\n\r\x01\x1f\x7f", "\x85\xa0\xad", "é€😀",
             "\u2028\u200b\ufeff", "\U000e0001"]
    while len(texts) < n:
        cps = [rng.choice((rng.randint(1, 0x7f), rng.randint(0x80, 0x7ff),
                           rng.randint(0x800, 0xffff), rng.randint(0x10000, 0x10ffff),
                           ord("'"), ord('"'), ord("\\"))) for _ in range(rng.randint(0, 12))]
        text = "".join(chr(c) for c in cps if not 0xd800 <= c <= 0xdfff)
        # unassigned code points: pyformat.c writes them as they are, Python escapes them
        if not any(unicodedata.category(ch) == "Cn" for ch in text):
            texts.append(text)
    return texts


def check_all(lib, n):
    buf = ctypes.create_string_buffer(4096)
    for x in _doubles(n):
        lib.fw_py_repr_double(x, buf, len(buf))
        assert buf.value.decode() == repr(x), x
        for p in PRECISIONS:
            lib.fw_py_format_g(x, p, buf, len(buf))
            assert buf.value.decode() == format(x, f".{p}g"), (x, p)
    for text in _texts(n):
        lib.fw_py_repr_str(text.encode(), buf, len(buf))   # (no NUL inside: a C string)
        assert buf.value.decode() == repr(text), text


def test_equal_to_python(lib):
    check_all(lib, 4000)


def test_equal_to_python_under_a_decimal_comma_locale(lib, decimal_comma_locale):
    check_all(lib, 1000)


def test_a_small_buffer_truncates_at_a_whole_piece(lib):
    """A text that does not fit stops before the piece that does not (never in the middle of a
    UTF-8 character) and is NUL-terminated; None is Python's."""
    buf = ctypes.create_string_buffer(8)
    lib.fw_py_repr_str("ab€€".encode(), buf, 8)            # 'ab€ is 6 bytes, € 3 more
    assert buf.value.decode() == "'ab€"
    lib.fw_py_repr_str(None, buf, 8)
    assert buf.value == b"None"
    lib.fw_py_repr_double(-2.2250738585072014e-308, buf, 8)
    assert buf.value == b"-2."                              # "2250738585072014" did not fit
    lib.fw_py_repr_double(1.5, buf, 1)
    assert buf.value == b""


def test_invalid_utf8_is_quoted_byte_by_byte(lib):
    """Bytes a Python str cannot hold (no UTF-8): \\xNN each, the rest as Python's repr."""
    buf = ctypes.create_string_buffer(64)
    lib.fw_py_repr_str(b"a\xff\xc3(\xe2\x82", buf, len(buf))
    assert buf.value == rb"'a\xff\xc3(\xe2\x82'"


def test_compiles_for_windows():
    """pyformat.c builds with mingw-w64 too (compile only) where that compiler exists."""
    mingw = shutil.which("x86_64-w64-mingw32-gcc")
    if mingw is None:
        pytest.skip("x86_64-w64-mingw32-gcc not installed")
    subprocess.run([mingw, "-c", "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror",
                    f"-I{CMODEL}", str(CMODEL / "pyformat.c"), "-o", os.devnull],
                   check=True, capture_output=True, text=True)
