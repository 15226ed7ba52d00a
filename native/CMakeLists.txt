# qpsafe._native: QP mode's tick in C++ (docs/native.md). Built by the top-level CMakeLists.txt.
# Pinocchio's templates are used header-only (no link to the wheel's libpinocchio), ProxSuite's
# dense QP from its headers, Eigen from cmeel-eigen, Boost's headers from cmeel-boost: all found in
# the cmeel prefix of the Python environment (site-packages/cmeel.prefix), or CMEEL_PREFIX.
cmake_minimum_required(VERSION 3.15...3.30)
project(qpsafe_native LANGUAGES CXX)

find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT RESULT_VARIABLE _rc)
if(NOT _rc EQUAL 0)
  message(FATAL_ERROR "nanobind is not installed for ${Python_EXECUTABLE}")
endif()
find_package(nanobind CONFIG REQUIRED)

# The prefix: every site-packages of the interpreter (also the target environment's under an
# isolated build), the first holding pinocchio's, proxsuite's and Eigen's headers.
if(DEFINED ENV{CMEEL_PREFIX})
  set(CMEEL_PREFIX "$ENV{CMEEL_PREFIX}")
else()
  execute_process(COMMAND "${Python_EXECUTABLE}" -c
    "import sys, sysconfig, os\nc = [sysconfig.get_paths()[k] for k in ('purelib', 'platlib')] + sys.path\nfor p in c:\n    d = os.path.join(p, 'cmeel.prefix')\n    if all(os.path.isdir(os.path.join(d, 'include', h)) for h in ('pinocchio', 'proxsuite', 'eigen3', 'boost')):\n        print(d); break"
    OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE CMEEL_PREFIX)
endif()
if(NOT CMEEL_PREFIX)
  message(FATAL_ERROR "no cmeel prefix with the pinocchio, proxsuite, eigen3 and boost headers "
                      "(install pin, proxsuite and cmeel-eigen first)")
endif()
message(STATUS "headers from ${CMEEL_PREFIX}/include")

nanobind_add_module(_native NB_STATIC tick.cpp kinematics.cpp prox.cpp check.cpp)
target_include_directories(_native SYSTEM PRIVATE "${CMEEL_PREFIX}/include" "${CMEEL_PREFIX}/include/eigen3")
target_compile_features(_native PRIVATE cxx_std_17)
# -ffp-contract=off: no fused multiply-add, every product and sum rounded as written, so that the
# row check rounds exactly as qpsafe.monitor.row_holds (proofs bind that order). No fast-math.
target_compile_options(_native PRIVATE -O3 -ffp-contract=off -fno-fast-math)
# Pinocchio's joint variant has more alternatives than Boost.MPL's preprocessed limits (as its own
# CMake target sets them)
target_compile_definitions(_native PRIVATE BOOST_MPL_LIMIT_LIST_SIZE=30 BOOST_MPL_LIMIT_VECTOR_SIZE=30
                           BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS BOOST_FUSION_INVOKE_MAX_ARITY=12)
