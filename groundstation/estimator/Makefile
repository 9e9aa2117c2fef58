# The state estimator (C++17, Eigen): the process nc_estimator and the core's unit tests, plain and under
# ASan/UBSan (nc_estimator_sanitize, nc_estimator_test_sanitize). From the repository root:
#   make -C groundstation/estimator OUT=../../build/groundstation LCM_CPP=../../build/lcm/cpp
# (run `make lcm` first: LCM_CPP holds the generated nclcm/*.hpp). Never built with -ffast-math: the filter's
# NaN/Inf rejection relies on IEEE semantics (kalman.cpp refuses to compile under it).
OUT ?= ../../build/groundstation
LCM_CPP ?= ../../build/lcm/cpp
# The pinned PyPI lcm wheel ships the headers and liblcm.
LCM_PREFIX ?= ../../.venv/lib/python3.11/site-packages
EIGEN ?= /usr/include/eigen3

CXX ?= g++
CXXFLAGS_COMMON := -std=c++17 -Wall -Wextra -Werror -Wshadow -I. -I$(LCM_CPP) -isystem $(EIGEN) \
	-isystem $(LCM_PREFIX)/include
OPT := -O2
# -fno-var-tracking: with UBSan, variable tracking over Eigen quadruples the compile time (35 s -> 8 s here).
SANITIZE := -O1 -g -fno-var-tracking -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all
LCM_LIBS := -L$(LCM_PREFIX)/lib -llcm -Wl,-rpath,$(abspath $(LCM_PREFIX)/lib)

CORE := kalman.cpp
HEADERS := kalman.hpp mocap_decode.hpp
GENERATED := $(LCM_CPP)/nclcm/mocap_frame_t.hpp $(LCM_CPP)/nclcm/state_estimate_t.hpp \
	$(LCM_CPP)/nclcm/heartbeat_t.hpp $(LCM_CPP)/nclcm/episode_reset_t.hpp

.PHONY: all clean
all: $(OUT)/nc_estimator $(OUT)/nc_estimator_test $(OUT)/nc_estimator_test_sanitize $(OUT)/nc_estimator_sanitize

$(OUT)/obj/kalman.o: $(CORE) $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS_COMMON) $(OPT) -c $< -o $@

$(OUT)/obj/kalman_sanitize.o: $(CORE) $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS_COMMON) $(SANITIZE) -c $< -o $@

$(OUT)/nc_estimator: nc_estimator.cpp $(OUT)/obj/kalman.o $(HEADERS) $(GENERATED)
	@mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS_COMMON) $(OPT) nc_estimator.cpp $(OUT)/obj/kalman.o $(LCM_LIBS) -o $@

# The process under ASan/UBSan too, for the live test's malformed input.
$(OUT)/nc_estimator_sanitize: nc_estimator.cpp $(OUT)/obj/kalman_sanitize.o $(HEADERS) $(GENERATED)
	@mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS_COMMON) $(SANITIZE) nc_estimator.cpp $(OUT)/obj/kalman_sanitize.o $(LCM_LIBS) -o $@

$(OUT)/nc_estimator_test: nc_estimator_test.cpp $(OUT)/obj/kalman.o $(HEADERS) $(GENERATED)
	@mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS_COMMON) $(OPT) nc_estimator_test.cpp $(OUT)/obj/kalman.o -o $@

$(OUT)/nc_estimator_test_sanitize: nc_estimator_test.cpp $(OUT)/obj/kalman_sanitize.o $(HEADERS) $(GENERATED)
	@mkdir -p $(OUT)
	$(CXX) $(CXXFLAGS_COMMON) $(SANITIZE) nc_estimator_test.cpp $(OUT)/obj/kalman_sanitize.o -o $@

clean:
	rm -rf $(OUT)/nc_estimator $(OUT)/nc_estimator_sanitize $(OUT)/nc_estimator_test $(OUT)/nc_estimator_test_sanitize \
		$(OUT)/obj
