# Host build of the firmware core: unit tests and the SIL binary (gcc, no ESP-IDF).
CC ?= gcc
CFLAGS ?= -std=c11 -Wall -Wextra -Werror -pedantic -Wconversion -Wsign-conversion -O2 -g
CORE := ../core
BUILD := build
VECTORS := $(CORE)/vectors/frames.txt

.PHONY: all test clean cross-rv32 main fuzz fuzz-long

all: $(BUILD)/test_core $(BUILD)/tombo_sil

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/test_core: test_core.c $(CORE)/tombo_proto.c $(CORE)/tombo_proto.h | $(BUILD)
	$(CC) $(CFLAGS) -I$(CORE) test_core.c $(CORE)/tombo_proto.c -o $@

$(BUILD)/tombo_sil: sil.c $(CORE)/tombo_proto.c $(CORE)/tombo_proto.h | $(BUILD)
	$(CC) $(CFLAGS) -I$(CORE) sil.c $(CORE)/tombo_proto.c -o $@

test: $(BUILD)/test_core main fuzz
	./$(BUILD)/test_core $(VECTORS)

# The core under AddressSanitizer and UBSan, fed every kind of bad input (fuzz_proto.c). `make test` runs a
# short pass; `make fuzz-long FUZZ_BYTES=100000000 FUZZ_SEED=7` a long one (any failure aborts with the reason).
SAN_FLAGS := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
FUZZ_BYTES ?= 1000000
FUZZ_SEED ?= 1
$(BUILD)/fuzz_proto: fuzz_proto.c $(CORE)/tombo_proto.c $(CORE)/tombo_proto.h | $(BUILD)
	$(CC) $(CFLAGS) $(SAN_FLAGS) -I$(CORE) fuzz_proto.c $(CORE)/tombo_proto.c -o $@
fuzz: $(BUILD)/fuzz_proto
	ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 ./$(BUILD)/fuzz_proto $(FUZZ_BYTES) $(FUZZ_SEED)
fuzz-long: FUZZ_BYTES = 100000000
fuzz-long: fuzz

# main/ (the ESP-IDF glue) compiled against idf_shim/, the ESP-IDF v5 declarations it uses: checks our
# code against that API (types, arguments, warnings); the real build is `idf.py build` (see README).
MAIN_CFLAGS ?= -std=gnu17 -Wall -Wextra -Werror -Wconversion -O2
main: $(BUILD)/main.o
$(BUILD)/main.o: ../main/main.c ../main/board_config.h $(CORE)/tombo_proto.h $(wildcard idf_shim/*.h idf_shim/*/*.h) | $(BUILD)
	$(CC) $(MAIN_CFLAGS) -Iidf_shim -I$(CORE) -I../main -c ../main/main.c -o $@
	@echo "main/ compiles against the ESP-IDF v5 API shim: $@"

# The core alone for a 32-bit freestanding RISC-V target (ESP32-C3 class), which catches int-width
# assumptions: a cross gcc if one is on the PATH, else zig's clang (the `ziglang` wheel of the dev
# extra, which a fresh machine gets without root).
ZIG ?= python3 -m ziglang
ifneq ($(shell command -v riscv64-linux-gnu-gcc),)
RV32_CC ?= riscv64-linux-gnu-gcc
RV32_TARGET ?= -march=rv32imac -mabi=ilp32
else
RV32_CC ?= $(ZIG) cc
RV32_TARGET ?= -target riscv32-freestanding-none -mcpu=generic_rv32+m+a+c
endif

cross-rv32: | $(BUILD)
	$(RV32_CC) $(RV32_TARGET) -std=c11 -Wall -Wextra -Werror -pedantic -Wconversion -Wsign-conversion \
	  -ffreestanding -nostdlib -O2 -c $(CORE)/tombo_proto.c -o $(BUILD)/tombo_proto.rv32.o
	@echo "rv32 build OK: $(BUILD)/tombo_proto.rv32.o"

clean:
	rm -rf $(BUILD)
