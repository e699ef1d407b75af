# Builds the ADC board firmware for an Arduino Uno/Nano (ATmega328P, 16 MHz) with Debian's
# packaged Arduino core, and the simavr harness that runs it against the host driver.
#
#   make -C firmware_notes/adc_firmware          # build/adc_firmware.elf, .hex, build/adc_sim
#   make -C firmware_notes/adc_firmware size     # flash and RAM used
#   make -C firmware_notes/adc_firmware flash PORT=/dev/ttyACM0   # a real Uno (BOARD=nano for a Nano)
#
# Packages (Debian/Ubuntu): gcc-avr avr-libc arduino-core-avr (firmware);
# simavr libsimavr-dev libelf-dev pkg-config (harness); avrdude (flashing a real board).
# Warnings are errors in the sketch and the harness, not in the Arduino core (not ours to fix).

ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
BUILD       ?= build
MCU         ?= atmega328p
F_CPU       ?= 16000000L
CC_AVR      ?= avr-gcc
CXX_AVR     ?= avr-g++
OBJCOPY     ?= avr-objcopy
SIZE        ?= avr-size
CC          ?= cc
PKG_CONFIG  ?= pkg-config

CORE_DIR    := $(ARDUINO_DIR)/cores/arduino
VARIANT_DIR := $(ARDUINO_DIR)/variants/standard
CORE_C      := $(wildcard $(CORE_DIR)/*.c)
CORE_CXX    := $(wildcard $(CORE_DIR)/*.cpp)
CORE_S      := $(wildcard $(CORE_DIR)/*.S)
CORE_OBJS   := $(patsubst $(CORE_DIR)/%,$(BUILD)/core/%.o,$(CORE_C) $(CORE_CXX) $(CORE_S))

# As the Arduino IDE builds for the Uno (platform.txt), plus DECIMAL_DIG: the packaged
# core's WString.cpp uses it and avr-libc 2.0 does not define it.
DEFS     := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR -DDECIMAL_DIG=17
INCLUDES := -I$(CORE_DIR) -I$(VARIANT_DIR)
COMMON   := -Os -g -ffunction-sections -fdata-sections $(DEFS) $(INCLUDES)
CORE_CFLAGS   := $(COMMON) -std=gnu11 -w
CORE_CXXFLAGS := $(COMMON) -std=gnu++11 -fpermissive -fno-exceptions -fno-threadsafe-statics -w
SKETCH_FLAGS  := $(COMMON) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -Wall -Wextra -Werror
LDFLAGS_AVR   := -Os -g -mmcu=$(MCU) -Wl,--gc-sections

SIM_CFLAGS := -O2 -g -std=gnu11 -Wall -Wextra -Werror $(shell $(PKG_CONFIG) --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIM_LIBS   := $(shell $(PKG_CONFIG) --libs simavr 2>/dev/null || echo -lsimavr) -lelf -lutil

.PHONY: all firmware sim size flash clean
all: firmware sim
firmware: $(BUILD)/adc_firmware.elf $(BUILD)/adc_firmware.hex
sim: $(BUILD)/adc_sim

$(CORE_DIR)/Arduino.h:
	@echo "error: no Arduino core at $(ARDUINO_DIR): install the Debian packages gcc-avr avr-libc arduino-core-avr" >&2; exit 1

$(BUILD)/core/%.c.o: $(CORE_DIR)/%.c | $(CORE_DIR)/Arduino.h
	@mkdir -p $(dir $@)
	$(CC_AVR) $(CORE_CFLAGS) -c $< -o $@
$(BUILD)/core/%.cpp.o: $(CORE_DIR)/%.cpp | $(CORE_DIR)/Arduino.h
	@mkdir -p $(dir $@)
	$(CXX_AVR) $(CORE_CXXFLAGS) -c $< -o $@
$(BUILD)/core/%.S.o: $(CORE_DIR)/%.S | $(CORE_DIR)/Arduino.h
	@mkdir -p $(dir $@)
	$(CC_AVR) $(COMMON) -x assembler-with-cpp -c $< -o $@

$(BUILD)/core.a: $(CORE_OBJS)
	rm -f $@ && avr-ar rcs $@ $^

# The sketch is C++ as the IDE compiles it; it declares everything before use, so it needs
# none of the IDE's generated prototypes.
$(BUILD)/adc_firmware.ino.o: adc_firmware.ino | $(CORE_DIR)/Arduino.h
	@mkdir -p $(BUILD)
	$(CXX_AVR) $(SKETCH_FLAGS) -x c++ -c $< -o $@

$(BUILD)/adc_firmware.elf: $(BUILD)/adc_firmware.ino.o $(BUILD)/core.a
	$(CC_AVR) $(LDFLAGS_AVR) -o $@ $^ -lm
	@$(SIZE) -C --mcu=$(MCU) $@ | grep -E "Program|Data"

$(BUILD)/adc_firmware.hex: $(BUILD)/adc_firmware.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

$(BUILD)/adc_sim: sim/adc_sim.c
	@mkdir -p $(BUILD)
	@test -f /usr/include/simavr/sim_avr.h || { echo "error: no simavr headers: install the Debian packages simavr libsimavr-dev libelf-dev" >&2; exit 1; }
	$(CC) $(SIM_CFLAGS) -o $@ $< $(SIM_LIBS)

size: $(BUILD)/adc_firmware.elf
	$(SIZE) -C --mcu=$(MCU) $<

# A real board over its bootloader: the Uno's is 115200 baud, an (old-bootloader) Nano's 57600.
BOARD ?= uno
PORT  ?= /dev/ttyACM0
ifeq ($(BOARD),nano)
FLASH_BAUD ?= 57600
else
FLASH_BAUD ?= 115200
endif
flash: $(BUILD)/adc_firmware.hex
	avrdude -p m328p -c arduino -P $(PORT) -b $(FLASH_BAUD) -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
