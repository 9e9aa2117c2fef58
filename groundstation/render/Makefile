# nc_render, the OSMesa trajectory renderer: plain (-O2) and under ASan/UBSan for the tests.
#   make -C groundstation/render OUT=../../build/groundstation PARAMS_INCLUDE=../../build/include
OUT ?= ../../build/groundstation
PARAMS_INCLUDE ?= ../../build/include
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Werror -pedantic -Wshadow -ffp-contract=off -I. -I$(PARAMS_INCLUDE)
LDLIBS := -lOSMesa -lpng16 -lm
SRCS := nc_render.c nc_render_csv.c nc_render_err.c nc_render_gl.c nc_render_layout.c nc_render_png.c \
	nc_render_raster.c nc_render_scene.c
HDRS := nc_render_csv.h nc_render_err.h nc_render_gl.h nc_render_layout.h nc_render_png.h nc_render_raster.h \
	nc_render_scene.h nc_font.h
DEPS := $(SRCS) $(HDRS) $(PARAMS_INCLUDE)/netcatch_params.h Makefile

.PHONY: all clean
all: $(OUT)/nc_render $(OUT)/nc_render_sanitize

# each binary compiles every source in one command: no object files, so the two builds cannot mix theirs
$(OUT)/nc_render: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O2 $(SRCS) $(LDLIBS) -o $@

$(OUT)/nc_render_sanitize: $(DEPS)
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS_COMMON) -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all \
		$(SRCS) $(LDLIBS) -o $@

clean:
	rm -f $(OUT)/nc_render $(OUT)/nc_render_sanitize
