# libnc_bf_bridge: the pursuer airframe's physics (sim_c's model) in lockstep with Betaflight's SITL, for the
# vehicle process (groundstation/betaflight/bridge.py); plain and under ASan/UBSan.
#   make -C groundstation/betaflight OUT=../../build/groundstation PARAMS_INCLUDE=../../build/include
OUT ?= ../../build/groundstation
PARAMS_INCLUDE ?= ../../build/include
SIM := ../../sim_c
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -pedantic -Wshadow -ffp-contract=off -fPIC -pthread -I$(SIM) \
	-I$(PARAMS_INCLUDE)
SOURCES := nc_bf_bridge.c $(SIM)/nc_quad.c $(SIM)/nc_land.c $(SIM)/nc_sim_api.c $(SIM)/nc_control.c $(SIM)/nc_task.c
DEPS := $(SOURCES) nc_bf_bridge.h $(wildcard $(SIM)/*.h) $(PARAMS_INCLUDE)/netcatch_params.h Makefile

.PHONY: all clean
all: $(OUT)/libnc_bf_bridge.so $(OUT)/libnc_bf_bridge_sanitize.so

$(OUT)/libnc_bf_bridge.so: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O2 -shared $(SOURCES) -lm -o $@

$(OUT)/libnc_bf_bridge_sanitize.so: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all \
		-shared $(SOURCES) -lm -o $@

clean:
	rm -f $(OUT)/libnc_bf_bridge.so $(OUT)/libnc_bf_bridge_sanitize.so
