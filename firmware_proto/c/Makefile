# Reference C implementation of the PIC link protocol (firmware_proto/SPEC.md).
# `make test` builds the host test with cc and runs it over every golden vector and every
# PIC behaviour scenario (alice_pic.c).
CC      ?= cc
CFLAGS  ?= -std=c99 -O2 -Wall -Wextra -Wpedantic -Wconversion -Werror
VECTORS := $(sort $(wildcard ../vectors/*.json))
BUILD   ?= build

.PHONY: test sanitize clean

test: $(BUILD)/test_vectors
	$(BUILD)/test_vectors $(VECTORS)

SOURCES := test_vectors.c json_min.c alice_proto.c alice_pic.c

$(BUILD)/test_vectors: $(SOURCES) alice_proto.h alice_pic.h json_min.h | $(BUILD)
	$(CC) $(CFLAGS) -DALICE_PROTO_FIELD_NAMES -o $@ $(SOURCES)

# the same test under AddressSanitizer + UndefinedBehaviorSanitizer (needs libasan/libubsan)
sanitize: | $(BUILD)
	$(CC) -std=c99 -g -O1 -fsanitize=address,undefined -fno-omit-frame-pointer -Wall -Wextra \
	  -DALICE_PROTO_FIELD_NAMES -o $(BUILD)/test_vectors_san $(SOURCES)
	$(BUILD)/test_vectors_san $(VECTORS)

$(BUILD):
	mkdir -p $(BUILD)

clean:
	rm -rf $(BUILD)
