# The C simulator: a shared library for the bindings (double, and float32 with NC_SIM_FLOAT32), plain and
# under ASan/UBSan for the tests. The top-level Makefile passes OUT and the parameter header's folder.
OUT ?= ../build/sim_c
PARAMS_INCLUDE ?= ../build/include
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -pedantic -Wshadow -ffp-contract=off -fPIC -I. -I$(PARAMS_INCLUDE)
SRC := nc_quad.c nc_sim_api.c nc_control.c nc_task.c nc_sil.c
DEPS := $(SRC) $(wildcard *.h) $(PARAMS_INCLUDE)/netcatch_params.h

.PHONY: all
all: $(OUT)/libnc_sim.so $(OUT)/libnc_sim_f32.so $(OUT)/libnc_sim_sanitize.so

$(OUT)/libnc_sim.so: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O2 -shared $(SRC) -lm -o $@

$(OUT)/libnc_sim_f32.so: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O2 -DNC_SIM_FLOAT32 -shared $(SRC) -lm -o $@

$(OUT)/libnc_sim_sanitize.so: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -shared $(SRC) -lm -o $@

# The SIL library: the simulator plus the firmware runtime and one exported model (MODEL_DIR).
MODEL_DIR ?= ../build/export/float
FIRMWARE := ../firmware
VARIANT := $(shell grep -q 'NC_MODEL_VARIANT_INT8 1' $(MODEL_DIR)/nc_model.h 2>/dev/null && echo int8 || echo float)
FW_SRC := $(FIRMWARE)/policy/nc_policy_$(VARIANT).c $(FIRMWARE)/policy/nc_crc32.c $(FIRMWARE)/core/nc_fc.c
SIL_OUT ?= $(OUT)/sil-$(notdir $(MODEL_DIR))
.PHONY: sil
sil: $(SIL_OUT)/libnc_sil.so
$(SIL_OUT)/libnc_sil.so: $(DEPS) $(FW_SRC) $(MODEL_DIR)/nc_model.h $(wildcard $(FIRMWARE)/policy/*.h $(FIRMWARE)/core/*.h)
	@mkdir -p $(SIL_OUT)
	$(CC) $(CFLAGS_COMMON) -O2 -march=native -DNC_SIL_WITH_FIRMWARE -I$(FIRMWARE)/policy -I$(FIRMWARE)/core \
		-I$(MODEL_DIR) -shared $(SRC) $(FW_SRC) -lm -o $@
