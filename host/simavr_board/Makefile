# Builds the emulated-board harness: build/arssmc-board
# Needs libsimavr-dev and libelf-dev (Debian: apt-get install libsimavr-dev libelf-dev pkg-config).

CC      ?= cc
CFLAGS  ?= -O2 -g
CFLAGS  += -std=gnu11 -Wall -Wextra -Werror
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)
LDLIBS  += $(SIMAVR_LIBS) -lelf -lm

BUILD   := build
TARGET  := $(BUILD)/arssmc-board
# the harness, one concern per file (board.h lists them)
SRCS    := main.c command.c run.c uart.c pty.c pins.c regions.c probes.c boot.c byte_queue.c util.c
HDRS    := board.h

.PHONY: all clean check-deps

all: $(TARGET)

check-deps:
	@test -f /usr/include/simavr/sim_avr.h || pkg-config --exists simavr || \
	  { echo "error: libsimavr-dev is not installed (apt-get install libsimavr-dev libelf-dev)" >&2; exit 1; }

$(TARGET): $(SRCS) $(HDRS) Makefile | check-deps
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(SIMAVR_CFLAGS) -o $@ $(SRCS) $(LDFLAGS) $(LDLIBS)

clean:
	rm -rf $(BUILD)
