# nc_render, the OSMesa trajectory renderer: plain (-O2) and under ASan/UBSan for the tests.
#   make -C groundstation/render OUT=../../build/groundstation PARAMS_INCLUDE=../../build/include
OUT ?= ../../build/groundstation
PARAMS_INCLUDE ?= ../../build/include
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -pedantic -Wshadow -ffp-contract=off -I. -I$(PARAMS_INCLUDE)
LDLIBS := -lOSMesa -lpng16 -lm
DEPS := nc_render.c nc_font.h $(PARAMS_INCLUDE)/netcatch_params.h Makefile

.PHONY: all clean
all: $(OUT)/nc_render $(OUT)/nc_render_sanitize

$(OUT)/nc_render: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O2 nc_render.c $(LDLIBS) -o $@

$(OUT)/nc_render_sanitize: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all \
		nc_render.c $(LDLIBS) -o $@

clean:
	rm -f $(OUT)/nc_render $(OUT)/nc_render_sanitize
