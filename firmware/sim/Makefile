# firmware/sim/Makefile: the simavr firmware-in-the-loop harness (needs libsimavr-dev).
CC      ?= gcc
BUILD   := build
# pkg-config's simavr.pc requires libelf.pc, which Debian's libsimavr-dev does not pull in: fall back.
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)
SRC     := ../rig_actuator
CFLAGS  := -std=gnu11 -O2 -g -Wall -Wextra -Werror -I$(SRC) $(patsubst -I%,-isystem %,$(SIMAVR_CFLAGS))
LDLIBS  := $(SIMAVR_LIBS) -lutil -lm

.PHONY: all clean
all: $(BUILD)/rig_simavr

# --calibrated writes the EEPROM record through the firmware's own calibration_store (and its CRC, protocol.c,
# which pulls in the rest of the portable logic).
LOGIC   := $(SRC)/calibration.c $(SRC)/protocol.c $(SRC)/controller.c $(SRC)/sync_led.c $(SRC)/cobs.c

$(BUILD)/rig_simavr: rig_simavr.c plant.c plant.h $(LOGIC) $(wildcard $(SRC)/*.h) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ rig_simavr.c plant.c $(LOGIC) $(LDLIBS)

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
