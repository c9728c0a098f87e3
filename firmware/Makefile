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
