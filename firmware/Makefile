# The flight-computer policy runtime: host and Cortex-M4F builds of one exported model (int8: also Cortex-M3).
#   make -C firmware MODEL_DIR=../build/export/float OUT=../build/firmware/float host m4f
# MODEL_DIR is a `netcatch export` folder (its nc_model.h); the kernels come from policy/.
# The top-level Makefile passes the paths and the generated parameter header.
MODEL_DIR ?= ../build/export/float
OUT ?= ../build/firmware/$(notdir $(MODEL_DIR))
PARAMS_INCLUDE ?= ../build/include
VARIANT := $(shell grep -q 'NC_MODEL_VARIANT_INT8 1' $(MODEL_DIR)/nc_model.h 2>/dev/null && echo int8 || echo float)

# -ffp-contract=off: the float kernel's fmaf calls are the only fused operations (bit-exactness);
# never -ffast-math.
WARN := -std=c99 -Wall -Wextra -Werror -pedantic -Wshadow -Wstrict-prototypes -ffp-contract=off
# The int8 kernel takes the optimised dense layer of the target where it has one (policy/nc_policy_int8.h: SMLAD on
# Cortex-M4, AVX2 on a host with it); NC_KERNEL=reference builds every target on the portable reference layer.
NC_KERNEL ?= optimised
ifeq ($(filter optimised reference,$(NC_KERNEL)),)
$(error NC_KERNEL=$(NC_KERNEL): optimised or reference)
endif
INCLUDES := -Ipolicy -Icore -I$(MODEL_DIR) -I$(PARAMS_INCLUDE) $(if $(filter reference,$(NC_KERNEL)),-DNC_KERNEL_REFERENCE)
POLICY_SRC := policy/nc_policy_$(VARIANT).c policy/nc_crc32.c
CORE_SRC := core/nc_fc.c core/nc_vectors.c core/nc_can.c core/nc_link.c
HOST_OPT ?= -O2
# The host build uses the build machine's instructions (FMA: fmaf inline, not a libm call). Portable
# builds can pass HOST_ARCH=; results do not change (fmaf is exact either way), only speed.
HOST_ARCH ?= -march=native
SANITIZE := -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer

M4F_CC := arm-none-eabi-gcc
M4F_FLAGS := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -O2 -ffunction-sections -fdata-sections
M4F_LINK_FLAGS := -Lports/m4f -nostartfiles --specs=rdimon.specs -Wl,--gc-sections
M4F_LINK := -T ports/m4f/m4f.ld $(M4F_LINK_FLAGS)
# Cortex-M3 (no FPU, no DSP extension; QEMU mps2-an385, the an386's memory map): the int8 test runner with
# soft-float, whose inference path must hold no float instruction and call no soft-float routine.
M3_FLAGS := -mcpu=cortex-m3 -mthumb -mfloat-abi=soft -O2 -ffunction-sections -fdata-sections

HOST_BINS := $(OUT)/host/nc_policy $(OUT)/host/nc_fc_test $(OUT)/host/nc_bench $(OUT)/host/nc_can_tool \
	$(OUT)/host/nc_fc_link
SAN_BINS := $(OUT)/host-sanitize/nc_policy $(OUT)/host-sanitize/nc_fc_test $(OUT)/host-sanitize/nc_can_tool \
	$(OUT)/host-sanitize/nc_fc_link
DEPS := $(POLICY_SRC) $(CORE_SRC) $(wildcard policy/*.h core/*.h) $(MODEL_DIR)/nc_model.h $(PARAMS_INCLUDE)/netcatch_can.h

# int8 exports also build the host tools on the reference layer (the tests compare the two, the benchmark times
# both) and the Cortex-M3 image.
REF_BINS := $(OUT)/host-reference/nc_policy $(OUT)/host-reference/nc_bench
.PHONY: host host-reference sanitize m4f m3 all fuzz
all: host sanitize m4f $(if $(filter int8,$(VARIANT)),host-reference m3)
host: $(HOST_BINS)
host-reference: $(REF_BINS)
sanitize: $(SAN_BINS)
m4f: $(OUT)/m4f/nc_firmware.elf $(OUT)/m4f/nc_fc_link.elf
m3: $(OUT)/m3/nc_firmware.elf

$(OUT)/host/%: ports/host/%_main.c $(DEPS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(HOST_OPT) $(HOST_ARCH) $(INCLUDES) $(POLICY_SRC) $(CORE_SRC) $< -lm -o $@

$(OUT)/host-reference/%: ports/host/%_main.c $(DEPS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(HOST_OPT) $(HOST_ARCH) $(INCLUDES) -DNC_KERNEL_REFERENCE $(POLICY_SRC) $(CORE_SRC) $< -lm -o $@

$(OUT)/host-sanitize/%: ports/host/%_main.c $(DEPS)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(SANITIZE) $(HOST_ARCH) $(INCLUDES) $(POLICY_SRC) $(CORE_SRC) $< -lm -o $@

$(OUT)/m4f/nc_firmware.elf: ports/m4f/main.c ports/m4f/startup.c ports/m4f/m4f.ld ports/m4f/m4f_sections.ld $(DEPS)
	@mkdir -p $(dir $@)
	$(M4F_CC) $(WARN) $(M4F_FLAGS) $(INCLUDES) $(POLICY_SRC) $(CORE_SRC) ports/m4f/main.c ports/m4f/startup.c \
		$(M4F_LINK) -lm -o $@
	arm-none-eabi-size $@ | tee $(OUT)/m4f/size.txt

$(OUT)/m3/nc_firmware.elf: ports/m4f/main.c ports/m4f/startup.c ports/m4f/m4f.ld ports/m4f/m4f_sections.ld $(DEPS)
	@mkdir -p $(dir $@)
	$(M4F_CC) $(WARN) $(M3_FLAGS) $(INCLUDES) $(POLICY_SRC) $(CORE_SRC) ports/m4f/main.c ports/m4f/startup.c \
		$(M4F_LINK) -Wl,-Map=$(OUT)/m3/nc_firmware.map -lm -o $@
	arm-none-eabi-size $@ | tee $(OUT)/m3/size.txt

# The CAN link on a UART (python-can `serial` framing), the M4F twin of ports/host/nc_fc_link_main.c, for QEMU's
# ast1030-evb (ports/m4f/board_ast1030.c: a 16550 UART with a receive FIFO).
$(OUT)/m4f/nc_fc_link.elf: ports/m4f/link_main.c ports/m4f/board_ast1030.c ports/m4f/board.h \
		ports/m4f/startup.c ports/m4f/ast1030.ld ports/m4f/m4f_sections.ld $(DEPS)
	@mkdir -p $(dir $@)
	$(M4F_CC) $(WARN) $(M4F_FLAGS) $(INCLUDES) $(POLICY_SRC) $(CORE_SRC) ports/m4f/link_main.c \
		ports/m4f/board_ast1030.c ports/m4f/startup.c -T ports/m4f/ast1030.ld $(M4F_LINK_FLAGS) -lm -o $@

# libFuzzer (clang) over the CAN codec and the runtime: `make fuzz` builds OUT/fuzz/nc_link_fuzz; run it with
# e.g. -runs=10000000 (the top-level `make fuzz`) or briefly in the tests.
$(OUT)/fuzz/nc_link_fuzz: fuzz/nc_link_fuzz.c fuzz/nc_can_record.h $(DEPS)
	@mkdir -p $(dir $@)
	clang -std=c99 -Wall -Wextra -Werror -ffp-contract=off -g -O1 -fsanitize=fuzzer,address,undefined \
		-fno-sanitize-recover=all $(INCLUDES) $(POLICY_SRC) $(CORE_SRC) $< -lm -o $@
fuzz: $(OUT)/fuzz/nc_link_fuzz
