# Builds the FMU binaries of the blocks listed in ${BLOCKS}, which `cosim build` writes
# together with each block's generated model.h. Not meant to be run by
# hand: `cosim build` configures it, builds it and packs the .fmu files.
cmake_minimum_required(VERSION 3.16)
project(robocosim_fmus C)

set(FMI_HEADERS "" CACHE PATH "folder with fmi2Functions.h and fmi3Functions.h (fmpy/c-code)")
set(GENERATED "" CACHE PATH "folder with one <Block>_fmi<v>/model.h per FMU")
set(BLOCKS "" CACHE FILEPATH "the robocosim_fmu() calls of the FMUs to build")
set(COMPONENTS "${CMAKE_CURRENT_SOURCE_DIR}/../components" CACHE PATH "the block equations")
option(SANITIZE "build with AddressSanitizer and UndefinedBehaviorSanitizer (the tests' fuzzer)" OFF)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

set(SHELL_DIR "${CMAKE_CURRENT_SOURCE_DIR}/shell")

# robocosim_fmu(<Block> <fmi version> <component sources...>)
function(robocosim_fmu block version)
  set(target ${block}_fmi${version})
  set(sources ${SHELL_DIR}/instance.c ${SHELL_DIR}/fmi${version}.c)
  foreach(src ${ARGN})
    list(APPEND sources ${COMPONENTS}/${src})
  endforeach()
  add_library(${target} MODULE ${sources})
  target_include_directories(${target} PRIVATE ${GENERATED}/${target} ${COMPONENTS} ${SHELL_DIR})
  target_include_directories(${target} SYSTEM PRIVATE ${FMI_HEADERS})
  # -ffp-contract=off: no fused multiply-adds (GCC's default on aarch64), so that every
  # platform's binary does the same arithmetic and gives the same bits as linux64's
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror -fvisibility=hidden
                         -ffp-contract=off)
  if(WIN32)
    # the FMI headers mark the fmi* functions dllexport, which then alone leave the DLL; the
    # MinGW runtime linked in statically, so that it needs nothing beyond Windows itself
    target_link_options(${target} PRIVATE -static -Wl,--no-undefined)
  else()
    target_link_options(${target} PRIVATE -Wl,--version-script=${SHELL_DIR}/exports.map
                        -Wl,--no-undefined -Wl,--as-needed)
    target_link_libraries(${target} PRIVATE m)
  endif()
  if(SANITIZE)
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-sanitize-recover=all
                           -fno-omit-frame-pointer -O1 -g)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
  set_target_properties(${target} PROPERTIES PREFIX "" OUTPUT_NAME ${block}
                        LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/${target})
endfunction()

include(${BLOCKS})
