# qpsafe's build (scikit-build-core, pyproject.toml): the pure-Python package always; the compiled
# QP tick qpsafe._native (native/, docs/native.md) when it builds. The extension is optional: with
# QPSAFE_NATIVE_BUILD=0, without a C++ compiler, without the Pinocchio/ProxSuite/Eigen/Boost headers
# (they ship in the pin, proxsuite and cmeel-eigen wheels), or when its compile fails, the wheel
# holds the Python package alone and the Python tick (the reference) runs.
cmake_minimum_required(VERSION 3.15...3.30)
project(qpsafe LANGUAGES NONE)

if(SKBUILD_STATE STREQUAL "editable")
  # An editable install (make test) imports qpsafe from the checkout through a .pth, as setuptools'
  # editable installs do: after PYTHONPATH, so that a copy of the package on PYTHONPATH (the
  # mutation runs of tools/mutate.py) is the one imported (pyproject.toml: no packages in the
  # editable wheel). The native module is copied next to the sources (below), as build_ext --inplace.
  set(_editable ON)
  file(WRITE "${CMAKE_BINARY_DIR}/qpsafe_checkout.pth" "${CMAKE_SOURCE_DIR}\n")
  install(FILES "${CMAKE_BINARY_DIR}/qpsafe_checkout.pth" DESTINATION ".")
  file(GLOB _stale "${CMAKE_SOURCE_DIR}/qpsafe/_native*.so")
  if(_stale)
    file(REMOVE ${_stale})
  endif()
else()
  set(_editable OFF)
  # Package data: the checkout's qpsafe/data holds links to configs/ and proofs/constants.toml; the
  # wheel gets real copies (tests/test_packaging.py), whatever the wheel builder does with links.
  install(FILES proofs/constants.toml DESTINATION qpsafe/data)
  install(DIRECTORY configs/ DESTINATION qpsafe/data/configs FILES_MATCHING PATTERN "*.toml" PATTERN "*.csv")
endif()

set(_want ON)
if(DEFINED ENV{QPSAFE_NATIVE_BUILD} AND "$ENV{QPSAFE_NATIVE_BUILD}" STREQUAL "0")
  set(_want OFF)
  message(STATUS "qpsafe: QPSAFE_NATIVE_BUILD=0: the native tick is not built (Python tick only)")
endif()

if(_want)
  include(CheckLanguage)
  check_language(CXX)
  if(NOT CMAKE_CXX_COMPILER)
    message(WARNING "qpsafe: no C++ compiler: the native tick is not built (Python tick only)")
    set(_want OFF)
  endif()
endif()

if(_want)
  # The native tick is a project of its own (native/CMakeLists.txt), configured and built here at
  # configure time so that a failure leaves the pure-Python wheel, never a failed install.
  if(NOT Python_EXECUTABLE)
    find_package(Python COMPONENTS Interpreter REQUIRED)
  endif()
  set(_bin "${CMAKE_BINARY_DIR}/native")
  string(TIMESTAMP _t0 "%s")
  execute_process(
    COMMAND "${CMAKE_COMMAND}" -S "${CMAKE_SOURCE_DIR}/native" -B "${_bin}"
            -DCMAKE_BUILD_TYPE=Release -DPython_EXECUTABLE=${Python_EXECUTABLE}
            -DCMAKE_CXX_COMPILER=${CMAKE_CXX_COMPILER}
    RESULT_VARIABLE _rc OUTPUT_VARIABLE _out ERROR_VARIABLE _err)
  if(_rc EQUAL 0)
    execute_process(COMMAND "${CMAKE_COMMAND}" --build "${_bin}" --parallel 3
                    RESULT_VARIABLE _rc OUTPUT_VARIABLE _out2 ERROR_VARIABLE _err2)
    string(APPEND _out "${_out2}")
    string(APPEND _err "${_err2}")
  endif()
  string(TIMESTAMP _t1 "%s")
  math(EXPR _dt "${_t1} - ${_t0}")
  file(GLOB _mods "${_bin}/_native*.so" "${_bin}/_native*.pyd")
  if(_rc EQUAL 0 AND _mods)
    message(STATUS "qpsafe: native tick built in ${_dt} s: ${_mods}")
    if(_editable)
      file(COPY ${_mods} DESTINATION "${CMAKE_SOURCE_DIR}/qpsafe")
    else()
      install(FILES ${_mods} DESTINATION qpsafe)
    endif()
  else()
    message(WARNING "qpsafe: the native tick did not build (${_dt} s; Python tick only):\n${_out}\n${_err}")
  endif()
endif()
