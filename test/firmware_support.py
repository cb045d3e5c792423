"""Builds the firmware for the tests that run it: the robot image (the emulated board runs it) and the
portable core as a host library (ctypes). A missing toolchain fails with the command that installs it;
`make test` installs it itself when it runs as root (Makefile target `toolchain`)."""
from __future__ import annotations

import ctypes
import functools
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
FIRMWARE = REPO / 'firmware'
ELF = FIRMWARE / 'build' / 'wmr_board.elf'
HOST_LIB = FIRMWARE / 'build' / 'host' / 'libwmr_core.so'
INSTALL = 'apt-get install -y gcc-arm-none-eabi binutils-arm-none-eabi gcc make'


@functools.cache
def build_firmware() -> Path:
    """`make -C firmware all host-lib` once per session; the path of the robot image."""
    missing = [tool for tool in ('make', 'gcc', 'arm-none-eabi-gcc') if shutil.which(tool) is None]
    if missing:
        pytest.fail(f'the firmware toolchain is missing ({", ".join(missing)}): run `{INSTALL}` (as root)')
    result = subprocess.run(['make', '-s', '-C', str(FIRMWARE), f'PYTHON={sys.executable}', 'all', 'host-lib'],
                            capture_output=True, text=True)
    if result.returncode != 0:
        pytest.fail(f'make -C firmware failed:\n{result.stdout}\n{result.stderr}')
    return ELF


@functools.cache
def core_library() -> ctypes.CDLL:
    """The portable core (firmware/core) built for the host, with the prototypes the tests call."""
    build_firmware()
    lib = ctypes.CDLL(str(HOST_LIB))
    lib.wmr_frame_encode.restype = ctypes.c_size_t
    lib.wmr_frame_encode.argtypes = [ctypes.c_uint8, ctypes.c_uint8, ctypes.c_uint16, ctypes.c_char_p,
                                     ctypes.c_size_t, ctypes.c_char_p, ctypes.c_size_t]
    lib.wmr_decoder_init.argtypes = [ctypes.c_void_p]
    lib.wmr_decoder_feed.restype = ctypes.c_bool
    lib.wmr_decoder_feed.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.POINTER(CFrame)]
    return lib


class CFrame(ctypes.Structure):
    """wmr_frame (firmware/core/wmr_frame.h)."""

    _fields_ = [('version', ctypes.c_uint8), ('type', ctypes.c_uint8), ('seq', ctypes.c_uint16),
                ('payload_len', ctypes.c_uint8), ('payload', ctypes.POINTER(ctypes.c_uint8))]


class CDecoderCounters(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint32) for name in ('bytes', 'frames', 'crc_errors', 'framing_errors', 'sequence_gaps')]


class CDecoder(ctypes.Structure):
    """wmr_decoder (firmware/core/wmr_frame.h): the counters are read from it."""

    _fields_ = [('pending', ctypes.c_uint8 * 129), ('decoded', ctypes.c_uint8 * 128), ('pending_len', ctypes.c_size_t),
                ('discarding', ctypes.c_bool), ('have_seq', ctypes.c_bool), ('last_seq', ctypes.c_uint16),
                ('counters', CDecoderCounters)]
