# lqd-fw: rover-base firmware (C99). See README.md.
#   make                 host build: build/lqd-fw
#   make test            -Wall -Wextra -Werror build, C unit tests, short sanitizer fuzz run
#   make fuzz            >= 100 000 frames into the parser under ASan + UBSan (FUZZ_FRAMES, FUZZ_SEED)
#   make cross           STM32F411 (Cortex-M4F) image with arm-none-eabi-gcc
#   PYTHON=...           the python whose pymavlink generates the MAVLink C headers

PYTHON ?= python3
CC ?= cc
BUILD := build
FUZZ_FRAMES ?= 200000
FUZZ_FRAMES_TEST ?= $(FUZZ_FRAMES)
FUZZ_SEED ?= 1

WARN := -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes -Wmissing-prototypes
CSTD := -std=c99 -pedantic
MAV_INC := -isystem $(BUILD)/mavlink -I$(BUILD)/mavlink
CFLAGS ?= -O2 -g
ALL_CFLAGS := $(CSTD) $(WARN) $(CFLAGS) -Isrc $(MAV_INC)
LDLIBS := -lm
SAN := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer

CORE_SRC := src/params.c src/control.c src/estimator.c src/vehicle.c src/gcs.c src/fw.c
HOST_SRC := host/hal_host.c host/physics_proto.c host/physics_internal.c host/main.c
TEST_SRC := tests/test_main.c tests/test_hal.c tests/test_params.c tests/test_control.c \
            tests/test_parser.c tests/test_vehicle.c tests/test_physics_proto.c \
            host/physics_proto.c host/physics_internal.c
FUZZ_SRC := tests/fuzz_parser.c tests/test_hal.c
HEADERS := $(wildcard src/*.h host/*.h tests/*.h)
MAVGEN_STAMP := $(BUILD)/mavlink/mavlink_dialect.h

.PHONY: all test unit fuzz fuzz-short cross clean

all: $(BUILD)/lqd-fw

$(MAVGEN_STAMP): tools/gen_mavlink.py
	@mkdir -p $(BUILD)
	rm -rf $(BUILD)/mavlink
	$(PYTHON) tools/gen_mavlink.py $(BUILD)/mavlink > $(BUILD)/mavgen.log 2>&1 || { cat $(BUILD)/mavgen.log; exit 1; }

$(BUILD)/lqd-fw: $(CORE_SRC) $(HOST_SRC) $(HEADERS) $(MAVGEN_STAMP)
	$(CC) $(ALL_CFLAGS) -o $@ $(CORE_SRC) $(HOST_SRC) $(LDLIBS)

$(BUILD)/unit_tests: $(CORE_SRC) $(TEST_SRC) $(HEADERS) $(MAVGEN_STAMP)
	$(CC) $(ALL_CFLAGS) -Ihost $(SAN) -o $@ $(CORE_SRC) $(TEST_SRC) $(LDLIBS)

$(BUILD)/fuzz_parser: $(CORE_SRC) $(FUZZ_SRC) $(HEADERS) $(MAVGEN_STAMP)
	$(CC) $(ALL_CFLAGS) $(SAN) -o $@ $(CORE_SRC) $(FUZZ_SRC) $(LDLIBS)

unit: $(BUILD)/unit_tests
	$(BUILD)/unit_tests

fuzz-short: $(BUILD)/fuzz_parser
	$(BUILD)/fuzz_parser $(FUZZ_FRAMES_TEST) $(FUZZ_SEED)

test: $(BUILD)/lqd-fw unit fuzz-short

fuzz: $(BUILD)/fuzz_parser
	$(BUILD)/fuzz_parser $(FUZZ_FRAMES) $(FUZZ_SEED)

include cross/cross.mk

clean:
	rm -rf $(BUILD)
