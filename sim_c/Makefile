# The C simulator: a shared library for the bindings (double, and float32 with NC_SIM_FLOAT32), plain and
# under ASan/UBSan for the tests. The top-level Makefile passes OUT and the parameter header's folder.
OUT ?= ../build/sim_c
PARAMS_INCLUDE ?= ../build/include
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -pedantic -Wshadow -ffp-contract=off -fPIC -I. -I$(PARAMS_INCLUDE)
SRC := nc_quad.c nc_land.c nc_sim_api.c nc_control.c nc_task.c nc_sil.c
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

# The SIL library: the simulator plus the firmware runtime and one exported pursuer model (MODEL_DIR), and
# optionally an exported evader (EVADER_DIR), whose kernel is compiled a second time with its public
# symbols renamed (the model tables are file-static, so the two models do not clash).
MODEL_DIR ?=
EVADER_DIR ?=
FIRMWARE := ../firmware
variant_of = $(shell grep -q 'NC_MODEL_VARIANT_INT8 1' $(1)/nc_model.h 2>/dev/null && echo int8 || echo float)
VARIANT := $(call variant_of,$(MODEL_DIR))
FW_SRC := $(if $(MODEL_DIR),$(FIRMWARE)/policy/nc_policy_$(VARIANT).c $(FIRMWARE)/core/nc_fc.c) \
	$(FIRMWARE)/policy/nc_crc32.c
FW_FLAGS := -O2 -march=native -I$(FIRMWARE)/policy -I$(FIRMWARE)/core
EVADER_RENAME := -Dnc_policy_command=nc_evader_command -Dnc_policy_command_q16=nc_evader_command_q16 \
	-Dnc_policy_selftest=nc_evader_selftest -Dnc_policy_fingerprint=nc_evader_fingerprint \
	-Dnc_policy_variant=nc_evader_variant -Dnc_policy_kernel=nc_evader_kernel
SIL_OUT ?= $(OUT)/sil
.PHONY: sil
sil: $(SIL_OUT)/libnc_sil.so
$(SIL_OUT)/libnc_sil.so: $(DEPS) $(FW_SRC) $(if $(MODEL_DIR),$(MODEL_DIR)/nc_model.h) $(wildcard $(FIRMWARE)/policy/*.h $(FIRMWARE)/core/*.h) \
		$(if $(EVADER_DIR),$(EVADER_DIR)/nc_model.h)
	@mkdir -p $(SIL_OUT)
ifneq ($(EVADER_DIR),)
	$(CC) $(CFLAGS_COMMON) $(FW_FLAGS) $(EVADER_RENAME) -I$(EVADER_DIR) -c \
		$(FIRMWARE)/policy/nc_policy_$(call variant_of,$(EVADER_DIR)).c -o $(SIL_OUT)/evader_policy.o
endif
	$(CC) $(CFLAGS_COMMON) $(FW_FLAGS) $(if $(MODEL_DIR),-DNC_SIL_WITH_FIRMWARE -I$(MODEL_DIR)) \
		$(if $(EVADER_DIR),-DNC_SIL_WITH_EVADER) -shared $(SRC) \
		$(FW_SRC) $(if $(EVADER_DIR),$(SIL_OUT)/evader_policy.o) -lm -o $@
