# OSQP 0.6 and DAQP, the C solvers of the core: pinned PyPI sdists (sha256-checked), built as static
# position-independent libraries into a prefix (lib/libosqp.a, lib/libdaqp.a, include/osqp,
# include/daqp). One implementation for both routes:
#   include(cmake/modemap_deps.cmake) + modemap_build_deps(...)   from CMakeLists.txt (pip install .)
#   cmake -DPREFIX=P -DWORK=W [-DDOWNLOAD_DIRS=D1;D2] -P cmake/modemap_deps.cmake  (tools/build_deps.sh)
# Idempotent: a prefix whose .stamp names these pins is used as it is. Sources are never committed;
# the URL comes from the PyPI simple index (the only registry reachable), the hash from here.

set(MODEMAP_OSQP_SDIST osqp 0.6.7.post3 b0c5e0a721f21c9724097a4fd50108304d296468d124e16f34ac67046f7020e1)
set(MODEMAP_DAQP_SDIST daqp 0.11.0 2f27baf18d2acca14186498e651b34e0bed455627e777d3fd8ba655e7e40f920)
set(MODEMAP_DEPS_STAMP "osqp=0.6.7.post3 daqp=0.11.0 v3")

function(_modemap_deps_log)
  string(JOIN "" msg ${ARGN})
  message(STATUS "[modemap deps] ${msg}")
endfunction()

function(_modemap_run)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    string(JOIN " " cmd ${ARGN})
    message(FATAL_ERROR "[modemap deps] failed (${rc}): ${cmd}\n${out}\n${err}")
  endif()
endfunction()

# Path of the verified sdist NAME-VERSION.tar.gz: an existing copy in one of DOWNLOAD_DIRS whose
# sha256 matches, else downloaded into the first of them through the PyPI simple index.
function(_modemap_fetch_sdist out name version sha download_dirs)
  set(file_name "${name}-${version}.tar.gz")
  foreach(d IN LISTS download_dirs)
    if(EXISTS "${d}/${file_name}")
      file(SHA256 "${d}/${file_name}" have)
      if(have STREQUAL sha)
        set(${out} "${d}/${file_name}" PARENT_SCOPE)
        return()
      endif()
    endif()
  endforeach()
  list(GET download_dirs 0 dest_dir)
  file(MAKE_DIRECTORY "${dest_dir}")
  set(index_url "https://pypi.org/simple/${name}/")
  _modemap_deps_log("fetching ${file_name} (sha256 ${sha}) through ${index_url}")
  file(DOWNLOAD "${index_url}" "${dest_dir}/${name}-index.html" STATUS st TLS_VERIFY ON)
  list(GET st 0 code)
  if(NOT code EQUAL 0)
    list(GET st 1 why)
    message(FATAL_ERROR "[modemap deps] cannot read the PyPI index ${index_url}: ${why}. Put "
            "${file_name} (sha256 ${sha}) into ${dest_dir} or set MODEMAP_DEPS_PREFIX to a prefix "
            "built by tools/build_deps.sh.")
  endif()
  file(READ "${dest_dir}/${name}-index.html" index)
  file(REMOVE "${dest_dir}/${name}-index.html")
  string(REPLACE "." "\\." version_re "${version}")
  string(REGEX MATCH "href=\"([^\"]*/${name}-${version_re}\\.tar\\.gz)#sha256=${sha}\"" _ "${index}")
  if(NOT CMAKE_MATCH_1)
    message(FATAL_ERROR "[modemap deps] the PyPI index lists no ${file_name} with sha256 ${sha}")
  endif()
  set(part "${dest_dir}/${file_name}.part")
  file(DOWNLOAD "${CMAKE_MATCH_1}" "${part}" STATUS st TLS_VERIFY ON EXPECTED_HASH SHA256=${sha})
  list(GET st 0 code)
  if(NOT code EQUAL 0)
    list(GET st 1 why)
    file(REMOVE "${part}")
    message(FATAL_ERROR "[modemap deps] download of ${CMAKE_MATCH_1} failed: ${why}")
  endif()
  file(RENAME "${part}" "${dest_dir}/${file_name}")
  set(${out} "${dest_dir}/${file_name}" PARENT_SCOPE)
endfunction()

function(_modemap_extract out tarball work name)
  set(dir "${work}/src/${name}")
  file(REMOVE_RECURSE "${dir}")
  file(ARCHIVE_EXTRACT INPUT "${tarball}" DESTINATION "${dir}.x")
  file(GLOB top LIST_DIRECTORIES true "${dir}.x/*")
  file(RENAME "${top}" "${dir}")   # the sdist's single top directory name-version/
  file(REMOVE_RECURSE "${dir}.x")
  set(${out} "${dir}" PARENT_SCOPE)
endfunction()

# modemap_build_deps(PREFIX p WORK w DOWNLOAD_DIRS d... [GENERATOR g] [C_COMPILER c] [JOBS n])
function(modemap_build_deps)
  cmake_parse_arguments(A "" "PREFIX;WORK;GENERATOR;C_COMPILER;JOBS" "DOWNLOAD_DIRS" ${ARGN})
  if(EXISTS "${A_PREFIX}/.stamp" AND EXISTS "${A_PREFIX}/lib/libosqp.a" AND EXISTS "${A_PREFIX}/lib/libdaqp.a")
    file(READ "${A_PREFIX}/.stamp" have)
    string(STRIP "${have}" have)
    if(have STREQUAL MODEMAP_DEPS_STAMP)
      return()
    endif()
  endif()
  if(NOT A_JOBS)
    set(A_JOBS 2)
  endif()
  set(gen_args "")
  if(A_GENERATOR)
    list(APPEND gen_args -G "${A_GENERATOR}")
  endif()
  if(A_C_COMPILER)
    list(APPEND gen_args "-DCMAKE_C_COMPILER=${A_C_COMPILER}")
  endif()
  # Fresh build trees: a stale one (another checkout's copy of .cache) would refuse to configure.
  file(REMOVE_RECURSE "${A_WORK}/build/osqp" "${A_WORK}/build/daqp" "${A_WORK}/build/daqp-project")
  file(MAKE_DIRECTORY "${A_WORK}/src" "${A_PREFIX}/lib" "${A_PREFIX}/include/osqp" "${A_PREFIX}/include/daqp")

  # OSQP: its own CMake (osqp_sources/ of the sdist), only the static library.
  _modemap_fetch_sdist(osqp_tar ${MODEMAP_OSQP_SDIST} "${A_DOWNLOAD_DIRS}")
  _modemap_extract(osqp_dir "${osqp_tar}" "${A_WORK}" osqp)
  set(osqp_src "${osqp_dir}/osqp_sources")
  if(NOT EXISTS "${osqp_src}/examples/osqp_demo.c")  # the sdist lacks the demo its CMake wants
    file(WRITE "${osqp_src}/examples/osqp_demo.c" "int main(void) { return 0; }\n")
  endif()
  list(GET MODEMAP_OSQP_SDIST 1 osqp_version)
  _modemap_deps_log("building OSQP ${osqp_version} (static, PIC)")
  set(osqp_build "${A_WORK}/build/osqp")
  _modemap_run(${CMAKE_COMMAND} -S "${osqp_src}" -B "${osqp_build}" ${gen_args}
    -DCMAKE_BUILD_TYPE=Release -DCMAKE_POSITION_INDEPENDENT_CODE=ON "-DCMAKE_C_FLAGS=-O2 -fPIC"
    -DENABLE_MKL_PARDISO=OFF -DCTRLC=OFF -DPRINTING=OFF -DPROFILING=ON -DDLONG=ON -DUNITTESTS=OFF)
  _modemap_run(${CMAKE_COMMAND} --build "${osqp_build}" --target osqpstatic --parallel ${A_JOBS})
  file(GLOB_RECURSE osqp_lib "${osqp_build}/libosqp.a")
  list(GET osqp_lib 0 osqp_lib)
  file(COPY "${osqp_lib}" DESTINATION "${A_PREFIX}/lib")
  file(GLOB osqp_headers "${osqp_src}/include/*.h" "${osqp_build}/include/*.h")
  file(COPY ${osqp_headers} "${osqp_dir}/LICENSE" DESTINATION "${A_PREFIX}/include/osqp")

  # DAQP: csrc/ of the sdist, with the flags of its own build (PROFILING for the solve timer).
  _modemap_fetch_sdist(daqp_tar ${MODEMAP_DAQP_SDIST} "${A_DOWNLOAD_DIRS}")
  _modemap_extract(daqp_dir "${daqp_tar}" "${A_WORK}" daqp)
  set(daqp_proj "${A_WORK}/build/daqp-project")
  file(WRITE "${daqp_proj}/CMakeLists.txt"
    "cmake_minimum_required(VERSION 3.18)\nproject(modemap_daqp_build C)\n"
    "file(GLOB src \"${daqp_dir}/csrc/src/*.c\")\n"
    "add_library(daqp STATIC \${src})\n"
    "target_include_directories(daqp PRIVATE \"${daqp_dir}/csrc/include\")\n"
    "target_compile_definitions(daqp PRIVATE PROFILING)\n"
    "set_target_properties(daqp PROPERTIES POSITION_INDEPENDENT_CODE ON)\n")
  _modemap_deps_log("building DAQP (static, PIC)")
  set(daqp_build "${A_WORK}/build/daqp")
  _modemap_run(${CMAKE_COMMAND} -S "${daqp_proj}" -B "${daqp_build}" ${gen_args}
    -DCMAKE_BUILD_TYPE=Release "-DCMAKE_C_FLAGS_RELEASE=-O2")
  _modemap_run(${CMAKE_COMMAND} --build "${daqp_build}" --parallel ${A_JOBS})
  file(COPY "${daqp_build}/libdaqp.a" DESTINATION "${A_PREFIX}/lib")
  file(GLOB daqp_headers "${daqp_dir}/csrc/include/*.h")
  file(COPY ${daqp_headers} "${daqp_dir}/LICENSE" DESTINATION "${A_PREFIX}/include/daqp")

  file(WRITE "${A_PREFIX}/.stamp" "${MODEMAP_DEPS_STAMP}\n")
  _modemap_deps_log("installed into ${A_PREFIX}")
endfunction()

if(CMAKE_SCRIPT_MODE_FILE STREQUAL CMAKE_CURRENT_LIST_FILE)
  if(NOT PREFIX OR NOT WORK)
    message(FATAL_ERROR "usage: cmake -DPREFIX=DIR -DWORK=DIR [-DDOWNLOAD_DIRS=D1;D2] [-DJOBS=N] -P ${CMAKE_CURRENT_LIST_FILE}")
  endif()
  if(NOT DOWNLOAD_DIRS)
    set(DOWNLOAD_DIRS "${WORK}")
  endif()
  modemap_build_deps(PREFIX "${PREFIX}" WORK "${WORK}" DOWNLOAD_DIRS ${DOWNLOAD_DIRS} JOBS "${JOBS}")
endif()
