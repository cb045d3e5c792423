# STM32F407 motor-board firmware (docs/firmware.md).
#   make            the robot image build/wmr_board.elf, .bin, .map and the flash/RAM size report
#   make test       the portable core's host unit tests (system gcc, address + undefined sanitizers)
#   make host-lib   build/host/libwmr_core.so: the same core for the Python tests (ctypes)
CROSS ?= arm-none-eabi-
HOST_CC ?= gcc
PYTHON ?= $(firstword $(wildcard ../.venv/bin/python) python3)
BUILD := build
CONFIG := ../config/robot.yaml ../config/motor.yaml
VECTORS := ../docs/protocol_vectors.json

CORE := core/wmr_frame.c core/wmr_messages.c core/wmr_drive.c core/wmr_board.c
BSP := bsp/startup.c bsp/bsp.c bsp/main.c
WARNINGS := -std=c11 -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes -Wmissing-prototypes
MCU := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
TARGET_CFLAGS := $(MCU) $(WARNINGS) -Wdouble-promotion -O2 -g -ffreestanding -fno-common \
    -ffunction-sections -fdata-sections -Icore -Ibsp -I$(BUILD)
TARGET_LDFLAGS := $(MCU) -nostdlib -T bsp/stm32f407.ld -Wl,--gc-sections -Wl,-Map=$(BUILD)/wmr_board.map \
    -Wl,--print-memory-usage
HOST_CFLAGS := $(WARNINGS) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -Icore

.PHONY: all size test host-lib clean

all: $(BUILD)/wmr_board.bin size

$(BUILD)/wmr_robot_config.h: tools/gen_robot_config.py $(CONFIG) ../wmr_control/model.py
	mkdir -p $(BUILD)
	$(PYTHON) tools/gen_robot_config.py $(CONFIG) $@

$(BUILD)/wmr_board.elf: $(CORE) $(BSP) core/*.h bsp/*.h bsp/stm32f407.ld $(BUILD)/wmr_robot_config.h
	$(CROSS)gcc $(TARGET_CFLAGS) $(CORE) $(BSP) $(TARGET_LDFLAGS) -lgcc -o $@

$(BUILD)/wmr_board.bin: $(BUILD)/wmr_board.elf
	$(CROSS)objcopy -O binary $< $@

size: $(BUILD)/wmr_board.elf
	@echo "size report of $< (flash = text + data of 1024 KB, RAM = data + bss of 128 KB, the rest is stack):"
	@$(CROSS)size $< | awk 'NR == 2 {printf "  flash %d B (%.2f %%), RAM %d B (%.2f %%)\n", $$1 + $$2, ($$1 + $$2) / 10485.76, $$2 + $$3, ($$2 + $$3) / 1310.72}'

$(BUILD)/host/test_core: $(CORE) core/*.h test/test_core.c
	mkdir -p $(BUILD)/host
	$(HOST_CC) $(HOST_CFLAGS) $(CORE) test/test_core.c -lm -o $@

test: $(BUILD)/host/test_core
	$(BUILD)/host/test_core $(VECTORS)

host-lib: $(BUILD)/host/libwmr_core.so

$(BUILD)/host/libwmr_core.so: $(CORE) core/*.h
	mkdir -p $(BUILD)/host
	$(HOST_CC) $(WARNINGS) -O2 -fPIC -shared -Icore $(CORE) -o $@

clean:
	rm -rf $(BUILD)
