# Reference C implementation of the PIC link protocol (firmware_proto/SPEC.md).
# `make test` builds the host test with cc and runs it over every golden vector.
CC      ?= cc
CFLAGS  ?= -std=c99 -O2 -Wall -Wextra -Wpedantic -Wconversion -Werror
VECTORS := $(sort $(wildcard ../vectors/*.json))
BUILD   ?= build

.PHONY: test clean

test: $(BUILD)/test_vectors
	$(BUILD)/test_vectors $(VECTORS)

$(BUILD)/test_vectors: test_vectors.c json_min.c alice_proto.c alice_proto.h json_min.h | $(BUILD)
	$(CC) $(CFLAGS) -DALICE_PROTO_FIELD_NAMES -o $@ test_vectors.c json_min.c alice_proto.c

$(BUILD):
	mkdir -p $(BUILD)

clean:
	rm -rf $(BUILD)
