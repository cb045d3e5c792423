"""Timing budget of the firmware image, from the instructions it executes on the emulated board.

Runs build/wmr_board.elf armed in torque mode with 1 kHz telemetry and a host streaming HEARTBEAT and
WHEEL_TORQUE at 200 Hz for 2 s of board time, counts the instructions executed inside the control
step (wmr_board_step), the frame handling (wmr_board_receive) and per superloop pass, and converts
them to time on the 168 MHz Cortex-M4 at 1.0-1.5 cycles per instruction (0-wait-state ART hits to
mixed flash fetches and FPU latency). Prints the figures docs/firmware.md "Timing" quotes.
Run: .venv/bin/python bench/bench_firmware_timing.py (after make -C firmware).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from unicorn import UC_HOOK_CODE  # noqa: E402
from unicorn.arm_const import UC_ARM_REG_LR  # noqa: E402

from wmr_hw_bridge.messages import Configure, ControlMode, Heartbeat, WheelTorqueCommand, encode_message  # noqa: E402
from wmr_sim_stub.emulated_board import DEFAULT_ELF, EmulatedBoardFirmware  # noqa: E402

CORE_MHZ = 168
FUNCTIONS = ('wmr_board_step', 'wmr_board_receive', 'bsp_clock_us')


def function_ranges(elf: Path) -> dict[str, tuple[int, int]]:
    out = subprocess.run(['arm-none-eabi-nm', '-S', str(elf)], capture_output=True, text=True, check=True).stdout
    ranges = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] in FUNCTIONS:
            start = int(parts[0], 16)
            ranges[parts[3]] = (start, start + int(parts[1], 16))
    return ranges


def main() -> int:
    board = EmulatedBoardFirmware(DEFAULT_ELF)
    ranges = function_ranges(DEFAULT_ELF)
    step_start = ranges['wmr_board_step'][0]
    counts = {'total': 0, 'steps': [], 'in_step': 0, 'passes': 0}
    state = {'in_step': False, 'return': None}

    def on_instruction(uc, address, size, data):
        counts['total'] += 1
        if address == step_start:
            state['in_step'] = True
            state['return'] = uc.reg_read(UC_ARM_REG_LR) & ~1
            counts['steps'].append(0)
        elif state['in_step'] and address == state['return']:
            state['in_step'] = False
        if state['in_step']:
            counts['steps'][-1] += 1
        if address == ranges['bsp_clock_us'][0]:
            counts['passes'] += 1

    board.advance(0.05)
    seq = 0
    board.receive(encode_message(Configure(ControlMode.TORQUE, 200, 1000), seq), 0.05)
    board.advance(0.06)
    board._uc.hook_add(UC_HOOK_CODE, on_instruction, begin=0x08000000, end=0x08100000)
    board._uc.ctl_remove_cache(0x08000000, 0x08100000)   # blocks translated before the hook lack it
    t = 0.06
    while t < 2.06:
        seq += 1
        board.receive(encode_message(Heartbeat(True), seq), t)
        seq += 1
        board.receive(encode_message(WheelTorqueCommand(0.8, -0.4), seq), t + 0.0001)
        t += 0.005
        board.advance(t)
        board.take_output(1 << 20)
    steps = counts['steps']
    mean_step = sum(steps) / len(steps)
    per_pass = (counts['total'] - sum(steps)) / counts['passes']
    print(f'{len(steps)} control steps, {counts["passes"]} superloop passes in 2 s of board time, armed, '
          f'1 kHz telemetry, 400 host frames/s')
    print(f'control step (wmr_board_step): mean {mean_step:.0f}, max {max(steps)} instructions = '
          f'{mean_step / CORE_MHZ:.1f}-{1.5 * max(steps) / CORE_MHZ:.1f} µs of the 1000 µs period')
    print(f'rest of a pass (link, DMA, clock): mean {per_pass:.0f} instructions = {per_pass / CORE_MHZ:.2f}-'
          f'{1.5 * per_pass / CORE_MHZ:.2f} µs')
    print(f'{counts["total"] / 2.0 / 1e6:.2f} M instructions per second of board time in all (the emulated loop '
          f'passes every {2e6 / counts["passes"]:.0f} µs; on the board it polls continuously): the control work is at '
          f'most {1.5 * max(steps) / CORE_MHZ / 10:.1f} % of the period')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
