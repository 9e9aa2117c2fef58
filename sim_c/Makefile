# The C simulator: a shared library for the bindings (double, and float32 with NC_SIM_FLOAT32), plain and
# under ASan/UBSan for the tests. The top-level Makefile passes OUT and the parameter header's folder.
OUT ?= ../build/sim_c
PARAMS_INCLUDE ?= ../build/include
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -pedantic -Wshadow -ffp-contract=off -fPIC -I. -I$(PARAMS_INCLUDE)
SRC := nc_quad.c nc_sim_api.c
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
