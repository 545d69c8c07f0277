# Cross build for an STM32F411 ("Black Pill") with Debian's gcc-arm-none-eabi + newlib.
CROSS_CC ?= arm-none-eabi-gcc
CROSS_OBJCOPY ?= arm-none-eabi-objcopy
CROSS_SIZE ?= arm-none-eabi-size
CROSS_DIR := $(BUILD)/cross
CROSS_ARCH := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16
CROSS_CFLAGS := $(CSTD) $(WARN) -Os -g $(CROSS_ARCH) -ffunction-sections -fdata-sections \
                -Isrc $(MAV_INC) -DMAVLINK_COMM_NUM_BUFFERS=1
CROSS_LDFLAGS := $(CROSS_ARCH) -Tcross/stm32f411.ld -Wl,--gc-sections --specs=nano.specs \
                 --specs=nosys.specs -nostartfiles
CROSS_SRC := $(CORE_SRC) cross/hal_stm32f411.c cross/startup.c

cross: $(CROSS_DIR)/lqd-fw-stm32f411.bin

$(CROSS_DIR)/lqd-fw-stm32f411.elf: $(CROSS_SRC) $(HEADERS) cross/stm32f411.ld $(MAVGEN_STAMP)
	@command -v $(CROSS_CC) >/dev/null || { echo "make cross: $(CROSS_CC) not found (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"; exit 1; }
	@mkdir -p $(CROSS_DIR)
	$(CROSS_CC) $(CROSS_CFLAGS) $(CROSS_LDFLAGS) -o $@ $(CROSS_SRC) -lm
	$(CROSS_SIZE) $@

$(CROSS_DIR)/lqd-fw-stm32f411.bin: $(CROSS_DIR)/lqd-fw-stm32f411.elf
	$(CROSS_OBJCOPY) -O binary $< $@
