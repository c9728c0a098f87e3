# pipebot firmware: out-of-tree build of the host program and the SIL library.
#
#   make BUILD=../build/pipebot    host program and SIL library (what `pipebot build` runs)
#   make CC=clang CFLAGS="..."     any compiler; CFLAGS replaces the defaults
#   make CTRL=generic              the application calls the generic step
#   make batch BATCH_DIR=../hil/batch/c PLANT=DIR
#                                  the batched engine's library (see "batch" below)
#
# Inputs: this folder and $(GEN) (what `pipebot generate` wrote). Outputs go
# to $(OUT) only; nothing is written into the source tree.
#
# Folders: core/ (the control step and the supervisor; it includes neither
# codec/ nor ports/ nor the generated pb_messages.h), codec/ (serial framing:
# COBS, CRC-16), app/ (the application: joins the core and the generated
# codec), ports/ (one per target: host, SIL library, Cortex-M), fuzz/ (the
# libFuzzer harnesses).
#
# The control step: every build compiles both the generic pb_ctrl_step_q
# (core/pb_control.c, coefficients read at run time) and the step specialised
# to the design, pb_ctrl_step_design_q ($(GEN)/pb_ctrl_step_design.c). The
# application (app/pb_app_period.c) calls PB_CTRL_STEP, the specialised step by
# default; CTRL=generic adds -DPB_CTRL_GENERIC, which makes it the generic one
# (the default output folders then end in -generic, so the two never share
# stale objects). The Cortex-M images count the instructions of whichever is
# called.

# pipebot's default build folder (common/paths.py DEFAULT_BUILD_DIR), from this folder
BUILD ?= ../build/pipebot
GEN ?= $(BUILD)/generated
# GNU make defines CC=cc by default; pipebot's default is gcc.
ifeq ($(origin CC),default)
CC := gcc
endif
ifeq ($(CTRL),generic)
CTRL_DEFS := -DPB_CTRL_GENERIC
CTRL_STEP := pb_ctrl_step_q
CTRL_SUFFIX := -generic
else ifeq ($(CTRL),)
CTRL_DEFS :=
CTRL_STEP := pb_ctrl_step_design_q
CTRL_SUFFIX :=
else
$(error CTRL=$(CTRL): leave it unset (the specialised step) or set CTRL=generic)
endif
OUT ?= $(BUILD)/fw-$(notdir $(CC))$(CTRL_SUFFIX)

WARN := -std=c11 -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror
CFLAGS ?= $(WARN) -O2
# The SIL library is position independent; the flags above still apply.
PIC := -fPIC
CPPFLAGS += -Icore -Icodec -Iapp -I$(GEN) $(CTRL_DEFS)
POSIX_DEFS := -D_POSIX_C_SOURCE=200809L -D_DEFAULT_SOURCE

CORE := core/pb_control.c core/pb_supervisor.c $(GEN)/pb_ctrl_step_design.c
APP := app/pb_app.c app/pb_app_period.c
CODEC := codec/pb_crc16.c codec/pb_cobs.c codec/pb_serial_frame.c $(GEN)/pb_messages.c
HOST := $(wildcard ports/posix/*.c)
SIL := ports/sil/pb_sil.c

HEADERS := $(wildcard core/*.h codec/*.h app/*.h ports/posix/*.h ports/sil/*.h) $(GEN)/pb_design.h $(GEN)/pb_messages.h

.PHONY: all host sil clean
all: host sil
host: $(OUT)/pipebot-fw
sil: $(OUT)/libpipebot_sil.so

$(OUT)/pipebot-fw: $(CORE) $(APP) $(CODEC) $(HOST) $(HEADERS)
	@mkdir -p $(OUT)
	$(CC) $(CPPFLAGS) $(POSIX_DEFS) $(CFLAGS) -Iports/posix -o $@ $(CORE) $(APP) $(CODEC) $(HOST)

$(OUT)/libpipebot_sil.so: $(CORE) $(APP) $(CODEC) $(SIL) $(HEADERS)
	@mkdir -p $(OUT)
	$(CC) $(CPPFLAGS) $(CFLAGS) $(PIC) -shared -Iports/sil -o $@ $(CORE) $(APP) $(CODEC) $(SIL)

# ---- batch: N robots and N firmware instances in one C loop (hil/batch) -------
#
#   make batch BATCH_DIR=DIR PLANT=DIR PLANT_CFLAGS="..."  -> $(OUT)/libpipebot_batch.so
#
# The harness's library, built from this folder's SIL sources: the SIL
# library's sources plus the batch loop, BATCH_DIR/*.c (the harness's C,
# which lives beside it in hil/batch/c: from this folder ../hil/batch/c, in a
# checkout and in an install alike; nothing here includes it), and the plant
# model PLANT/pb_plant_model.c (generated from designer/model.py by
# hil/robot/plant_c.py write_plant_source). hil/batch/build.py
# build_batch_library passes BATCH_DIR, PLANT and its CFLAGS_PLANT as
# PLANT_CFLAGS. The plant is compiled apart with exactly those flags; the
# batch loop does float arithmetic too (the sensors' quantization), so it
# always gets -ffp-contract=off -fno-fast-math: no fused multiply-add, no
# reassociation. -Wl,-Bsymbolic binds the library's calls to its own
# functions inside it (direct calls, no PLT hop per message and per step):
# measured, the loop split over files is then as fast as it was in one.
PLANT ?= $(BUILD)/batch-plant
PLANT_CFLAGS ?= -std=c99 -O2 -ffp-contract=off -fno-fast-math
BATCH_DIR ?=
BATCH := $(if $(BATCH_DIR),$(sort $(wildcard $(BATCH_DIR)/*.c)))
BATCH_HEADERS := $(if $(BATCH_DIR),$(wildcard $(BATCH_DIR)/*.h))
BATCH_FP := -ffp-contract=off -fno-fast-math
ifneq ($(filter batch %/libpipebot_batch.so,$(MAKECMDGOALS)),)
ifeq ($(BATCH),)
$(error make batch: BATCH_DIR=$(BATCH_DIR) holds no C; pass the batch loop's folder, from here BATCH_DIR=../hil/batch/c)
endif
endif

$(OUT)/batch-obj/pb_plant_model.o: $(PLANT)/pb_plant_model.c $(PLANT)/pb_plant_model.h
	@mkdir -p $(@D)
	$(CC) $(PLANT_CFLAGS) $(PIC) -c -o $@ $<

$(OUT)/libpipebot_batch.so: $(CORE) $(APP) $(CODEC) $(SIL) $(BATCH) $(HEADERS) $(BATCH_HEADERS) \
		$(PLANT)/pb_plant_model.h $(OUT)/batch-obj/pb_plant_model.o
	$(CC) $(CPPFLAGS) $(CFLAGS) $(BATCH_FP) $(PIC) -shared -Wl,-Bsymbolic -Iports/sil -I$(BATCH_DIR) -I$(PLANT) -o $@ \
		$(CORE) $(APP) $(CODEC) $(SIL) $(BATCH) $(OUT)/batch-obj/pb_plant_model.o -lm

.PHONY: batch
batch: $(OUT)/libpipebot_batch.so

clean:
	rm -rf $(OUT)

# ---- cortex-m: the firmware on the robot's microcontroller ------------------
#
#   make cortex-m3 cortex-m4 BUILD=../build/pipebot    $(CM_OUT)/pipebot-fw-cortex-mN.elf (+ .map)
#
# Cortex-M3 (QEMU mps2-an385) and Cortex-M4 (mps2-an386, soft float: no FPU
# code), with arm-none-eabi-gcc: the same core and codec sources as the host,
# the port in ports/cortex-m. The output folder is $(OUT) when OUT is given,
# else $(BUILD)/fw-cortex-mN (fw-cortex-mN-generic with CTRL=generic); objects
# go to obj-cortex-mN/ inside it (kept for the size report,
# benchmarks/size_report.py).
# No C library beyond what the code calls (memcpy, memset from newlib-nano),
# libgcc for integer helpers; -Wl,--wrap=$(CTRL_STEP) (pb_ctrl_step_design_q,
# or pb_ctrl_step_q with CTRL=generic) routes the app's calls through the
# port's instruction counter (ports/cortex-m/pb_cm_main.c).
# CM_CFLAGS, not CFLAGS, so a host CFLAGS (sanitizers) never reaches the ARM build.

ARM_PREFIX ?= arm-none-eabi-
ARM_CC ?= $(ARM_PREFIX)gcc
CM_CFLAGS ?= $(WARN) -O2
CM_COMMON := -ffunction-sections -fdata-sections
CM_ARCH_cortex-m3 := -mcpu=cortex-m3 -mthumb -mfloat-abi=soft
CM_ARCH_cortex-m4 := -mcpu=cortex-m4 -mthumb -mfloat-abi=soft
CM_LD := ports/cortex-m/pb_cm.ld
CM_LDFLAGS := -nostdlib -T $(CM_LD) -Wl,--gc-sections -Wl,--wrap=$(CTRL_STEP) -Wl,--no-warn-rwx-segments
CM_LIBS := -lc_nano -lgcc
CM_PORT := $(wildcard ports/cortex-m/*.c)
CM_SRC := $(filter-out $(GEN)/%,$(CORE)) $(APP) codec/pb_crc16.c codec/pb_cobs.c codec/pb_serial_frame.c $(CM_PORT)
CM_GEN := pb_messages pb_ctrl_step_design
CM_HEADERS := $(wildcard core/*.h codec/*.h app/*.h ports/cortex-m/*.h) $(GEN)/pb_design.h $(GEN)/pb_messages.h
CM_CPPFLAGS := -Icore -Icodec -Iapp -I$(GEN) -Iports/cortex-m $(CTRL_DEFS)

ifeq ($(origin OUT),file)
CM_OUT_cortex-m3 := $(BUILD)/fw-cortex-m3$(CTRL_SUFFIX)
CM_OUT_cortex-m4 := $(BUILD)/fw-cortex-m4$(CTRL_SUFFIX)
else
CM_OUT_cortex-m3 := $(OUT)
CM_OUT_cortex-m4 := $(OUT)
endif

# $(1): cortex-m3 or cortex-m4
define CM_TARGET
CM_OBJ_$(1) := $$(patsubst %.c,$$(CM_OUT_$(1))/obj-$(1)/%.o,$$(CM_SRC)) $$(CM_GEN:%=$$(CM_OUT_$(1))/obj-$(1)/gen/%.o)

$$(CM_OUT_$(1))/obj-$(1)/%.o: %.c $$(CM_HEADERS)
	@mkdir -p $$(@D)
	$$(ARM_CC) $$(CM_CPPFLAGS) $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(CM_COMMON) -c -o $$@ $$<

$$(CM_OUT_$(1))/obj-$(1)/gen/%.o: $$(GEN)/%.c $$(CM_HEADERS)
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

# ---- cortex-m self-test: both control steps, bit-exact, on the target --------
#
#   make cortex-m3-selftest cortex-m4-selftest BUILD=../build/pipebot
#       -> $(ST_OUT_cortex-mN)/pipebot-selftest-cortex-mN.elf (+ .map)
#   make -s cortex-m3-flags | cortex-m4-flags
#       -> the compile flags of the images above, one line
#   make -s cortex-m-ldflags
#       -> their link flags (linker script as an absolute path), then on a
#          second line the libraries: for Cortex-M builds outside this
#          folder (benchmarks/cmsis_dsp) to use exactly
#
# Not the product: the generic step (core/pb_control.c) and the step
# specialised to the design ($(GEN)/pb_ctrl_step_design.c) side by side,
# driven by ports/cortex-m-selftest (inputs generated on the target from a
# seed, CRC-32 digests and mismatches reported on UART0), on the product
# port's start-up code, linker script, UART and SysTick. Same compiler and
# flags as the product image, no --wrap (nothing to count through). The
# output folder is $(OUT) when OUT is given, else $(BUILD)/selftest-cortex-mN.
# tests/test_cortex_m_selftest.py runs it in QEMU.

ST_DIR := ports/cortex-m-selftest
ST_SRC := core/pb_control.c $(wildcard $(ST_DIR)/*.c) ports/cortex-m/pb_cm_startup.c \
	ports/cortex-m/pb_cm_uart.c ports/cortex-m/pb_cm_time.c
ST_GEN_SRC := $(GEN)/pb_ctrl_step_design.c
ST_HEADERS := $(wildcard core/*.h ports/cortex-m/*.h $(ST_DIR)/*.h) $(GEN)/pb_design.h
ST_CPPFLAGS := -Icore -I$(GEN) -Iports/cortex-m -I$(ST_DIR)
ST_LDFLAGS := -nostdlib -T $(CM_LD) -Wl,--gc-sections -Wl,--no-warn-rwx-segments

ifeq ($(origin OUT),file)
ST_OUT_cortex-m3 := $(BUILD)/selftest-cortex-m3
ST_OUT_cortex-m4 := $(BUILD)/selftest-cortex-m4
else
ST_OUT_cortex-m3 := $(OUT)
ST_OUT_cortex-m4 := $(OUT)
endif

# $(1): cortex-m3 or cortex-m4
define ST_TARGET
ST_OBJ_$(1) := $$(patsubst %.c,$$(ST_OUT_$(1))/obj-selftest-$(1)/%.o,$$(ST_SRC)) \
	$$(ST_OUT_$(1))/obj-selftest-$(1)/gen/pb_ctrl_step_design.o

$$(ST_OUT_$(1))/obj-selftest-$(1)/%.o: %.c $$(ST_HEADERS)
	@mkdir -p $$(@D)
	$$(ARM_CC) $$(ST_CPPFLAGS) $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(CM_COMMON) -c -o $$@ $$<

$$(ST_OUT_$(1))/obj-selftest-$(1)/gen/pb_ctrl_step_design.o: $$(ST_GEN_SRC) $$(ST_HEADERS)
	@mkdir -p $$(@D)
	$$(ARM_CC) $$(ST_CPPFLAGS) $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(CM_COMMON) -c -o $$@ $$<

$$(ST_OUT_$(1))/pipebot-selftest-$(1).elf: $$(ST_OBJ_$(1)) $$(CM_LD)
	$$(ARM_CC) $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(ST_LDFLAGS) \
		-Wl,-Map=$$(ST_OUT_$(1))/pipebot-selftest-$(1).map -o $$@ $$(ST_OBJ_$(1)) $$(CM_LIBS)

.PHONY: $(1)-selftest $(1)-flags
$(1)-selftest: $$(ST_OUT_$(1))/pipebot-selftest-$(1).elf
$(1)-flags:
	@echo $$(CM_CFLAGS) $$(CM_ARCH_$(1)) $$(CM_COMMON)
endef

$(eval $(call ST_TARGET,cortex-m3))
$(eval $(call ST_TARGET,cortex-m4))

.PHONY: cortex-m-selftest cortex-m-ldflags
cortex-m-selftest: cortex-m3-selftest cortex-m4-selftest
cortex-m-ldflags:
	@echo $(subst $(CM_LD),$(abspath $(CM_LD)),$(ST_LDFLAGS))
	@echo $(CM_LIBS)

# ---- fuzz: libFuzzer harnesses for every parser of bytes from outside --------
#
#   make fuzz BUILD=../build/pipebot  -> $(FUZZ_OUT)/fuzz_HARNESS, one per harness:
#     deframer    the serial deframer, any stream in any chunks (codec/)
#     app         the generated decoders and the application, state kept
#                 across the messages of one input (app/, core/, $(GEN)/pb_messages.c)
#     socketcand  the socketcand client's parser (ports/posix/pb_socketcand_proto.c)
#     serial_app  structure-aware: valid frames (COBS + CRC) around mutated
#                 payloads, through the deframer into the application
#   make -s fuzz-harnesses       -> their names, one line
#
# clang only (-fsanitize=fuzzer; on Debian 12 the runtimes are in
# libclang-rt-14-dev), with ASan and UBSan, and UBSan's findings fatal.
# FUZZ_DEFS adds defines (tests/test_fuzz_c.py plants bugs with
# -DPB_FUZZ_PLANT=N). Run one with a fresh folder first, so that what it
# finds is not written into the committed seeds:
#   $(FUZZ_OUT)/fuzz_app -max_total_time=60 /tmp/new fuzz/corpus/app
# tests/fuzz_corpus.py writes the seeds (fuzz/corpus/HARNESS/; tests/test_fuzz_c.py
# checks that the committed ones are what it writes).

FUZZ_CC ?= clang
FUZZ_OUT ?= $(BUILD)/fuzz
FUZZ_CFLAGS ?= $(WARN) -g -O1 -fno-omit-frame-pointer
FUZZ_SAN := -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
FUZZ_DEFS ?=
FUZZ_HARNESSES := deframer app socketcand serial_app
FUZZ_CODEC := codec/pb_crc16.c codec/pb_cobs.c codec/pb_serial_frame.c
FUZZ_APP := core/pb_control.c core/pb_supervisor.c $(APP) $(GEN)/pb_ctrl_step_design.c $(GEN)/pb_messages.c
FUZZ_SRC_deframer := fuzz/fuzz_deframer.c $(FUZZ_CODEC)
FUZZ_SRC_app := fuzz/fuzz_app.c $(FUZZ_APP)
FUZZ_SRC_socketcand := fuzz/fuzz_socketcand.c ports/posix/pb_socketcand_proto.c
FUZZ_SRC_serial_app := fuzz/fuzz_serial_app.c $(FUZZ_CODEC) $(FUZZ_APP)
FUZZ_HEADERS := $(wildcard fuzz/*.h core/*.h codec/*.h app/*.h ports/posix/pb_socketcand_proto.h) \
	$(GEN)/pb_design.h $(GEN)/pb_messages.h
FUZZ_CPPFLAGS := -Ifuzz -Icore -Icodec -Iapp -Iports/posix -I$(GEN) $(CTRL_DEFS) $(FUZZ_DEFS)

# $(1): a harness name
define FUZZ_TARGET
$$(FUZZ_OUT)/fuzz_$(1): $$(FUZZ_SRC_$(1)) $$(FUZZ_HEADERS)
	@mkdir -p $$(@D)
	$$(FUZZ_CC) $$(FUZZ_CPPFLAGS) $$(FUZZ_CFLAGS) $$(FUZZ_SAN) -o $$@ $$(FUZZ_SRC_$(1))
endef
$(foreach h,$(FUZZ_HARNESSES),$(eval $(call FUZZ_TARGET,$(h))))

.PHONY: fuzz fuzz-harnesses
fuzz: $(FUZZ_HARNESSES:%=$(FUZZ_OUT)/fuzz_%)
fuzz-harnesses:
	@echo $(FUZZ_HARNESSES)
