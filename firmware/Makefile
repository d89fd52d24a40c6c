# Builds the ShapeSense firmware with avr-g++ against Debian's Arduino core (no PlatformIO needed),
# the native codec tests, and the simavr harness.
#   make            firmware .elf and .hex        make size    flash/RAM use, fails above budget
#   make test       native codec tests            make harness the simavr test harness
#   make flash PORT=/dev/ttyACM0 [BOARD=uno]      upload through the board's bootloader (avrdude); BOARD: uno,
#                                                 nano (Optiboot, 115200 baud) or nano-old (ATmegaBOOT, 57600)
#   make sketch     build/sketch/firmware.elf: the sketch-folder build, as the Arduino IDE does it

ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
CORE_DIR    := $(ARDUINO_DIR)/cores/arduino
VARIANT_DIR := $(ARDUINO_DIR)/variants/standard
MCU         := atmega328p
F_CPU       := 16000000L
BUILD       := build
PORT        ?= /dev/ttyACM0
BOARD       ?= uno
FLASH_BAUD_uno      := 115200
FLASH_BAUD_nano     := 115200
FLASH_BAUD_nano-old := 57600
FLASH_BAUD  := $(FLASH_BAUD_$(BOARD))
FLASH_BUDGET := 16384
RAM_BUDGET   := 1024

SOURCES  := $(wildcard src/*.cpp src/protocol/*.cpp)
HEADERS  := $(wildcard src/*.h src/protocol/*.h)
# The build id is the sources' hash in src/build_id.h (tools/build_id.py; the sketch folder and PlatformIO
# read the same header); `make BUILD_ID=0x...` sets another one.
BUILD_ID_FLAG := $(if $(BUILD_ID),-DBUILD_ID=$(BUILD_ID)UL)
CORE_C   := $(addprefix $(CORE_DIR)/,wiring.c wiring_digital.c hooks.c)
CORE_CPP := $(addprefix $(CORE_DIR)/,HardwareSerial.cpp HardwareSerial0.cpp Print.cpp main.cpp abi.cpp)

CC  := avr-gcc
CXX := avr-g++
COMMON := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \
          -DDECIMAL_DIG=__DECIMAL_DIG__ -DSERIAL_TX_BUFFER_SIZE=128 -DSERIAL_RX_BUFFER_SIZE=256 \
          -Os -g -flto -ffunction-sections -fdata-sections -Wall -Wextra \
          -I$(CORE_DIR) -I$(VARIANT_DIR) -Isrc
CFLAGS   := $(COMMON) -std=gnu11
CXXFLAGS := $(COMMON) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -fpermissive -Wno-error=narrowing
LDFLAGS  := -mmcu=$(MCU) -Os -flto -Wl,--gc-sections

APP_OBJ  := $(patsubst src/%.cpp,$(BUILD)/app/%.o,$(SOURCES))
CORE_OBJ := $(patsubst $(CORE_DIR)/%,$(BUILD)/core/%.o,$(CORE_C) $(CORE_CPP))
ELF := $(BUILD)/shapesense.elf
HEX := $(BUILD)/shapesense.hex

.PHONY: all size test harness flash clean sketch

all: $(ELF) $(HEX)

sketch:
	python3 ../tools/arduino_sketch.py . $(BUILD)/sketch

$(BUILD)/app/%.o: src/%.cpp $(HEADERS) src/build_id.h Makefile
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) $(BUILD_ID_FLAG) -c $< -o $@

src/build_id.h: $(SOURCES) $(filter-out src/build_id.h,$(HEADERS))
	@python3 ../tools/build_id.py

$(BUILD)/core/%.c.o: $(CORE_DIR)/%.c Makefile
	@mkdir -p $(dir $@)
	@$(CC) $(CFLAGS) -w -c $< -o $@

$(BUILD)/core/%.cpp.o: $(CORE_DIR)/%.cpp Makefile
	@mkdir -p $(dir $@)
	@$(CXX) $(CXXFLAGS) -w -c $< -o $@

$(BUILD)/core.a: $(CORE_OBJ)
	@rm -f $@
	avr-gcc-ar rcs $@ $^

$(ELF): $(APP_OBJ) $(BUILD)/core.a
	$(CXX) $(LDFLAGS) -o $@ $(APP_OBJ) $(BUILD)/core.a -lm

$(HEX): $(ELF)
	avr-objcopy -O ihex -R .eeprom $< $@

size: $(ELF) $(HEX)
	@python3 ../tools/firmware_size.py $(ELF) $(FLASH_BUDGET) $(RAM_BUDGET)

$(BUILD)/test_codec: test/test_codec.cpp src/protocol/codec.cpp $(HEADERS)
	@mkdir -p $(BUILD)
	g++ -std=c++17 -Wall -Wextra -Werror -O1 -fsanitize=address,undefined -o $@ test/test_codec.cpp src/protocol/codec.cpp

test: $(BUILD)/test_codec
	$(BUILD)/test_codec protocol_vectors.json

harness: $(BUILD)/simavr_harness

# the simulated board (the real ELF in simavr, six emulated HX711s) lives with its Python driver in ../sim/firmware
SIM := ../sim/firmware

$(BUILD)/simavr_harness: $(SIM)/simavr_harness.c $(SIM)/hx711_model.c $(SIM)/hx711_model.h
	@mkdir -p $(BUILD)
	gcc -std=gnu11 -O2 -Wall -Wextra -I/usr/include/simavr -o $@ $(SIM)/simavr_harness.c $(SIM)/hx711_model.c -lsimavr -lelf -lutil -lm

flash: $(HEX)
	@test -n "$(FLASH_BAUD)" || { echo "BOARD=$(BOARD): not a board this Makefile knows (uno, nano, nano-old)"; exit 2; }
	avrdude -p $(MCU) -c arduino -P $(PORT) -b $(FLASH_BAUD) -D -U flash:w:$(HEX):i

clean:
	rm -rf $(BUILD)
