# Linux on 64-bit ARM (FMI 3 aarch64-linux; FMI 2.0.4 takes FMI 3's platform tuple for platforms
# other than x86) with Debian's cross compiler (gcc-aarch64-linux-gnu, libc6-dev-arm64-cross).
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_FIND_ROOT_PATH /usr/aarch64-linux-gnu)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
# GCC 12.2's vectoriser for aarch64 (Debian 12) stops with an internal compiler error in
# vect_transform_reduction on components/plant.c at -O3; without it the arithmetic is the same
set(CMAKE_C_FLAGS_INIT "-fno-tree-vectorize")
