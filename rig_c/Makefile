# The rig side of protocol v2 as a C99 library (docs/rig-target.md).
#
#   make            build/libb2h_rig.a and build/libb2h_rig.so (-O2)
#   make check      the C test program under AddressSanitizer and UBSan, run
#   make bench      build/rig_timing: ns per tick and per datagram
#   make fuzz       the datagram fuzz target for FUZZ_SECONDS (default 20) under ASan and UBSan:
#                   libFuzzer if clang is there, else its own random driver
#   make O=DIR      build somewhere else; HHC_DIR=DIR to link an HHC exported beforehand
#                   (`bio2haptic export-c --tables ... --out DIR`); CC=... for a cross compiler
#   INTERACTIVE_DIR=DIR  link the interactive step of a case (`bio2haptic export-c --interactive CASE
#                   --out DIR`): the rig then accepts CONFIGURE for that case (docs/rig-protocol.md)
#
# Needs a C99 compiler and OpenSSL 3's libcrypto with its headers (Debian: libssl-dev).

O ?= build
PYTHON ?= python3
HHC_DIR ?= $(O)/hhc
OPENSSL_CFLAGS ?= $(shell pkg-config --cflags libcrypto 2>/dev/null)
OPENSSL_LIBS ?= $(shell pkg-config --libs libcrypto 2>/dev/null || echo -lcrypto)

# -ffp-contract=off: no fused multiply-add (ARM targets have it), so the duty is the same
# double on the target, here and in the Python controller.
WARN = -std=c99 -Wall -Wextra -Werror -ffp-contract=off
CPPFLAGS += -Iinclude -I$(HHC_DIR) $(OPENSSL_CFLAGS)
RELEASE = -O2 -fPIC
DEBUG = -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all
LDLIBS = $(OPENSSL_LIBS) -lm

SOURCES = src/rig.c src/wire.c src/mac.c src/controllers.c src/interactive_mode.c
HEADERS = include/b2h_rig.h src/wire.h src/mac.h src/interactive_mode.h $(HHC_DIR)/hhc.h
HHC = $(HHC_DIR)/hhc.c $(HHC_DIR)/hhc_core.c
INTERACTIVE_OBJECTS =
ifneq ($(INTERACTIVE_DIR),)
CPPFLAGS += -DB2H_INTERACTIVE -I$(INTERACTIVE_DIR)
HEADERS += $(INTERACTIVE_DIR)/interactive.h
HHC += $(INTERACTIVE_DIR)/interactive.c $(INTERACTIVE_DIR)/interactive_core.c
INTERACTIVE_OBJECTS = interactive.o interactive_core.o
endif

.PHONY: all check bench fuzz clean
all: $(O)/libb2h_rig.a $(O)/libb2h_rig.so

# The HHC step, generated from the same definition as the Python controller.
$(HHC_DIR)/hhc.h $(HHC_DIR)/hhc.c $(HHC_DIR)/hhc_core.c:
	cd .. && $(PYTHON) -m bio2haptic export-c --out "$(abspath $(HHC_DIR))" --force

$(O)/release/%.o: src/%.c $(HEADERS)
	@mkdir -p $(@D)
	$(CC) $(WARN) $(RELEASE) $(CPPFLAGS) -c $< -o $@
$(O)/debug/%.o: src/%.c $(HEADERS)
	@mkdir -p $(@D)
	$(CC) $(WARN) $(DEBUG) $(CPPFLAGS) -c $< -o $@
# CasADi's generated code has unused parameters: the one warning let through, for it only.
$(O)/release/hhc.o $(O)/release/hhc_core.o: $(O)/release/%.o: $(HHC_DIR)/%.c $(HEADERS)
	@mkdir -p $(@D)
	$(CC) $(WARN) -Wno-unused-parameter $(RELEASE) $(CPPFLAGS) -c $< -o $@
$(O)/debug/hhc.o $(O)/debug/hhc_core.o: $(O)/debug/%.o: $(HHC_DIR)/%.c $(HEADERS)
	@mkdir -p $(@D)
	$(CC) $(WARN) -Wno-unused-parameter $(DEBUG) $(CPPFLAGS) -c $< -o $@

# The generated interactive step, as the HHC: CasADi's unused parameters let through, for it only.
$(O)/release/interactive.o $(O)/release/interactive_core.o: $(O)/release/%.o: $(INTERACTIVE_DIR)/%.c $(HEADERS)
	@mkdir -p $(@D)
	$(CC) $(WARN) -Wno-unused-parameter $(RELEASE) $(CPPFLAGS) -c $< -o $@
$(O)/debug/interactive.o $(O)/debug/interactive_core.o: $(O)/debug/%.o: $(INTERACTIVE_DIR)/%.c $(HEADERS)
	@mkdir -p $(@D)
	$(CC) $(WARN) -Wno-unused-parameter $(DEBUG) $(CPPFLAGS) -c $< -o $@

OBJECTS = $(patsubst src/%.c,%.o,$(SOURCES)) hhc.o hhc_core.o $(INTERACTIVE_OBJECTS)

$(O)/libb2h_rig.a: $(addprefix $(O)/release/,$(OBJECTS))
	$(AR) rcs $@ $^
$(O)/libb2h_rig.so: $(addprefix $(O)/release/,$(OBJECTS))
	$(CC) -shared -o $@ $^ $(LDLIBS)

$(O)/test_rig: test/test_rig.c $(addprefix $(O)/debug/,$(OBJECTS))
	$(CC) $(WARN) $(DEBUG) $(CPPFLAGS) -Isrc $^ -o $@ $(LDLIBS)
check: $(O)/test_rig
	$(O)/test_rig

$(O)/rig_timing: bench/timing.c $(addprefix $(O)/release/,$(OBJECTS))
	$(CC) $(WARN) -O2 $(CPPFLAGS) -Isrc $^ -o $@ $(LDLIBS)
bench: $(O)/rig_timing

# The fuzz target: libFuzzer with clang; otherwise the same target behind a random driver.
FUZZ_SECONDS ?= 20
CLANG ?= $(shell command -v clang 2>/dev/null)
ifneq ($(CLANG),)
$(O)/fuzz_datagram: fuzz/fuzz_datagram.c $(SOURCES) $(HHC) $(HEADERS)
	$(CLANG) $(WARN) -Wno-unused-parameter -O1 -g -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
		$(CPPFLAGS) -Isrc fuzz/fuzz_datagram.c $(SOURCES) $(HHC) -o $@ $(LDLIBS)
fuzz: $(O)/fuzz_datagram
	$(O)/fuzz_datagram -max_total_time=$(FUZZ_SECONDS) -max_len=8192 -artifact_prefix=$(O)/
else
$(O)/fuzz_datagram: fuzz/fuzz_datagram.c $(addprefix $(O)/debug/,$(OBJECTS))
	$(CC) $(WARN) $(DEBUG) -DB2H_FUZZ_DRIVER $(CPPFLAGS) -Isrc $^ -o $@ $(LDLIBS)
fuzz: $(O)/fuzz_datagram
	$(O)/fuzz_datagram $(FUZZ_SECONDS)
endif

clean:
	rm -rf $(O)
