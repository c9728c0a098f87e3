# pipebot firmware: out-of-tree build of the host program and the SIL library.
#
#   make BUILD=../build            host program and SIL library
#   make CC=clang CFLAGS="..."     any compiler; CFLAGS replaces the defaults
#
# Inputs: this folder and $(GEN) (what `pipebot generate` wrote). Outputs go
# to $(OUT) only; nothing is written into the source tree.

BUILD ?= ../build
GEN ?= $(BUILD)/generated
# GNU make defines CC=cc by default; pipebot's default is gcc.
ifeq ($(origin CC),default)
CC := gcc
endif
OUT ?= $(BUILD)/fw-$(notdir $(CC))

WARN := -std=c11 -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror
CFLAGS ?= $(WARN) -O2
# The SIL library is position independent; the flags above still apply.
PIC := -fPIC
CPPFLAGS += -Icore -Icodec -I$(GEN)
POSIX_DEFS := -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE

CORE := core/pb_control.c core/pb_supervisor.c core/pb_app.c
CODEC := codec/pb_crc16.c codec/pb_cobs.c codec/pb_serial_frame.c $(GEN)/pb_messages.c
HOST := $(wildcard ports/posix/*.c)
SIL := ports/sil/pb_sil.c

HEADERS := $(wildcard core/*.h codec/*.h ports/posix/*.h ports/sil/*.h) $(GEN)/pb_design.h $(GEN)/pb_messages.h

.PHONY: all host sil clean
all: host sil
host: $(OUT)/pipebot-fw
sil: $(OUT)/libpipebot_sil.so

$(OUT)/pipebot-fw: $(CORE) $(CODEC) $(HOST) $(HEADERS)
	@mkdir -p $(OUT)
	$(CC) $(CPPFLAGS) $(POSIX_DEFS) $(CFLAGS) -Iports/posix -o $@ $(CORE) $(CODEC) $(HOST)

$(OUT)/libpipebot_sil.so: $(CORE) $(CODEC) $(SIL) $(HEADERS)
	@mkdir -p $(OUT)
	$(CC) $(CPPFLAGS) $(CFLAGS) $(PIC) -shared -Iports/sil -o $@ $(CORE) $(CODEC) $(SIL)

clean:
	rm -rf $(OUT)

# ---- cortex-m: the firmware on the robot's microcontroller ------------------
#
#   make cortex-m3 cortex-m4 BUILD=../build    $(CM_OUT)/pipebot-fw-cortex-mN.elf (+ .map)
#
# Cortex-M3 (QEMU mps2-an385) and Cortex-M4 (mps2-an386, soft float: no FPU
# code), with arm-none-eabi-gcc: the same core and codec sources as the host,
# the port in ports/cortex-m. The output folder is $(OUT) when OUT is given,
# else $(BUILD)/fw-cortex-mN; objects go to obj-cortex-mN/ inside it (kept
# for the size report, benchmarks/size_report.py).
# No C library beyond what the code calls (memcpy, memset from newlib-nano),
# libgcc for integer helpers; -Wl,--wrap=pb_ctrl_step_q routes the app's
# calls through the port's instruction counter (ports/cortex-m/pb_cm_main.c).
# CM_CFLAGS, not CFLAGS, so a host CFLAGS (sanitizers) never reaches the ARM build.

ARM_PREFIX ?= arm-none-eabi-
ARM_CC ?= $(ARM_PREFIX)gcc
CM_CFLAGS ?= $(WARN) -O2
CM_COMMON := -ffunction-sections -fdata-sections
CM_ARCH_cortex-m3 := -mcpu=cortex-m3 -mthumb -mfloat-abi=soft
CM_ARCH_cortex-m4 := -mcpu=cortex-m4 -mthumb -mfloat-abi=soft
CM_LD := ports/cortex-m/pb_cm.ld
CM_LDFLAGS := -nostdlib -T $(CM_LD) -Wl,--gc-sections -Wl,--wrap=pb_ctrl_step_q -Wl,--no-warn-rwx-segments
CM_LIBS := -lc_nano -lgcc
CM_PORT := $(wildcard ports/cortex-m/*.c)
CM_SRC := $(CORE) codec/pb_crc16.c codec/pb_cobs.c codec/pb_serial_frame.c $(CM_PORT)
CM_HEADERS := $(wildcard core/*.h codec/*.h ports/cortex-m/*.h) $(GEN)/pb_design.h $(GEN)/pb_messages.h
CM_CPPFLAGS := -Icore -Icodec -I$(GEN) -Iports/cortex-m

ifeq ($(origin OUT),file)
CM_OUT_cortex-m3 := $(BUILD)/fw-cortex-m3
CM_OUT_cortex-m4 := $(BUILD)/fw-cortex-m4
else
CM_OUT_cortex-m3 := $(OUT)
CM_OUT_cortex-m4 := $(OUT)
endif

# $(1): cortex-m3 or cortex-m4
define CM_TARGET
CM_OBJ_$(1) := $$(patsubst %.c,$$(CM_OUT_$(1))/obj-$(1)/%.o,$$(CM_SRC)) $$(CM_OUT_$(1))/obj-$(1)/gen/pb_messages.o

$$(CM_OUT_$(1))/obj-$(1)/%.o: %.c $$(CM_HEADERS)
	@mkdir -p $$(@D)
	$$(ARM_CC) $$(CM_CPPFLAGS) $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(CM_COMMON) -c -o $$@ $$<

$$(CM_OUT_$(1))/obj-$(1)/gen/pb_messages.o: $$(GEN)/pb_messages.c $$(CM_HEADERS)
	@mkdir -p $$(@D)
	$$(ARM_CC) $$(CM_CPPFLAGS) $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(CM_COMMON) -c -o $$@ $$<

$$(CM_OUT_$(1))/pipebot-fw-$(1).elf: $$(CM_OBJ_$(1)) $$(CM_LD)
	$$(ARM_CC) $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(CM_LDFLAGS) -Wl,-Map=$$(CM_OUT_$(1))/pipebot-fw-$(1).map \
		-o $$@ $$(CM_OBJ_$(1)) $$(CM_LIBS)

.PHONY: $(1)
$(1): $$(CM_OUT_$(1))/pipebot-fw-$(1).elf
endef

$(eval $(call CM_TARGET,cortex-m3))
$(eval $(call CM_TARGET,cortex-m4))

.PHONY: cortex-m clean-cortex-m
cortex-m: cortex-m3 cortex-m4
clean-cortex-m:
	rm -rf $(CM_OUT_cortex-m3) $(CM_OUT_cortex-m4)
