# nc_stallmon, the host-stall witness of a session (C11, pthreads, LCM's C API): plain and under ASan/UBSan.
#   make -C groundstation/stallmon OUT=../../build/groundstation LCM_C=../../build/lcm/c
# (run `make lcm` first: LCM_C holds the generated nclcm_*.c/h).
OUT ?= ../../build/groundstation
LCM_C ?= ../../build/lcm/c
LCM_PREFIX ?= ../../.venv/lib/python3.11/site-packages
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -Wshadow -pthread -I$(LCM_C) -isystem $(LCM_PREFIX)/include
LCM_LIBS := -L$(LCM_PREFIX)/lib -llcm -Wl,-rpath,$(abspath $(LCM_PREFIX)/lib)
SOURCES := nc_stallmon.c $(LCM_C)/nclcm_host_stall_t.c
DEPS := $(SOURCES) $(LCM_C)/nclcm_host_stall_t.h Makefile

.PHONY: all clean
all: $(OUT)/nc_stallmon $(OUT)/nc_stallmon_sanitize

$(OUT)/nc_stallmon: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O2 $(SOURCES) $(LCM_LIBS) -o $@

$(OUT)/nc_stallmon_sanitize: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all \
		$(SOURCES) $(LCM_LIBS) -o $@

clean:
	rm -f $(OUT)/nc_stallmon $(OUT)/nc_stallmon_sanitize
