# firmware/sim/Makefile: the simavr firmware-in-the-loop harness (needs libsimavr-dev).
CC      ?= gcc
BUILD   := build
# pkg-config's simavr.pc requires libelf.pc, which Debian's libsimavr-dev does not pull in: fall back.
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)
CFLAGS  := -std=gnu11 -O2 -g -Wall -Wextra -Werror $(patsubst -I%,-isystem %,$(SIMAVR_CFLAGS))
LDLIBS  := $(SIMAVR_LIBS) -lutil -lm

.PHONY: all clean
all: $(BUILD)/rig_simavr

$(BUILD)/rig_simavr: rig_simavr.c plant.c plant.h | $(BUILD)
	$(CC) $(CFLAGS) -o $@ rig_simavr.c plant.c $(LDLIBS)

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
