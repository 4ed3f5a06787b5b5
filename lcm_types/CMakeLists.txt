# The message types (LCM package modemap_lcm): C++ and Python bindings generated here at build
# time (never committed), the interface target modemap_lcmtypes (modemap::messages once installed:
# the generated headers + LCM), installed with the .lcm files as the component `messages`.
#
# LCM: the Debian packages (liblcm-dev through pkg-config, lcm-gen from liblcm-bin) first; else an
# LCM CMake config (e.g. the PyPI `lcm` wheel's, CMAKE_PREFIX_PATH=<site-packages>/lib/lcm/cmake).
# Without LCM the messages and the programs are skipped with a message (the library and the
# Python module still build).

set(MODEMAP_LCM_TYPES state_t command_t controller_status_t push_t environment_t
    environment_status_t)
set(_gen_dir ${CMAKE_CURRENT_BINARY_DIR}/gen)

find_package(PkgConfig QUIET)
if(PkgConfig_FOUND)
  pkg_check_modules(LCM QUIET IMPORTED_TARGET lcm)
endif()
find_program(MODEMAP_LCM_GEN lcm-gen)

set(_lcm_target "")
set(MODEMAP_LCM_VIA "")
if(LCM_FOUND AND MODEMAP_LCM_GEN)
  set(_lcm_target PkgConfig::LCM)
  set(MODEMAP_LCM_VIA pkgconfig)
else()
  find_package(lcm CONFIG QUIET)
  if(lcm_FOUND)
    # The wheel's config exports the targets `lcm` and `lcm-gen` (no namespace).
    if(TARGET lcm::lcm)
      set(_lcm_target lcm::lcm)
    elseif(TARGET lcm)
      set(_lcm_target lcm)
    endif()
    set(MODEMAP_LCM_VIA config)
    if(NOT MODEMAP_LCM_GEN AND TARGET lcm-gen)
      set(MODEMAP_LCM_GEN $<TARGET_FILE:lcm-gen>)
    endif()
  endif()
endif()
set(MODEMAP_LCM_VIA "${MODEMAP_LCM_VIA}" PARENT_SCOPE)
if(NOT _lcm_target OR NOT MODEMAP_LCM_GEN)
  message(WARNING "LCM (liblcm-dev + lcm-gen) not found: the message types, modemap-sim and "
                  "modemap-controller are not built. Install liblcm-dev liblcm-bin libglib2.0-dev "
                  "(tools/setup.sh does).")
  return()
endif()

# lcm-gen for each type: lcm-gen --cpp -> gen/modemap_lcm/T.hpp, --python -> gen/python/modemap_lcm/T.py
set(_headers "")
set(_pyfiles "")
set(_sources "")
foreach(t ${MODEMAP_LCM_TYPES})
  list(APPEND _headers ${_gen_dir}/modemap_lcm/${t}.hpp)
  list(APPEND _pyfiles ${_gen_dir}/python/modemap_lcm/${t}.py)
  list(APPEND _sources ${CMAKE_CURRENT_SOURCE_DIR}/${t}.lcm)
endforeach()
add_custom_command(
  OUTPUT ${_headers} ${_pyfiles}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${_gen_dir}/python
  COMMAND ${MODEMAP_LCM_GEN} --cpp --cpp-hpath ${_gen_dir} ${_sources}
  COMMAND ${MODEMAP_LCM_GEN} --python --ppath ${_gen_dir}/python ${_sources}
  DEPENDS ${_sources}
  COMMENT "lcm-gen: C++ and Python bindings of lcm_types/*.lcm"
  VERBATIM)
add_custom_target(modemap_lcm_gen ALL DEPENDS ${_headers} ${_pyfiles})
add_library(modemap_lcmtypes INTERFACE)
add_dependencies(modemap_lcmtypes modemap_lcm_gen)
# Installed: include/modemap_lcm/ of a prefix, modemap/lcm_types/cpp/modemap_lcm/ of the wheel
# (relative to the install prefix, the wheel's root).
if(DEFINED SKBUILD)
  set(_installed_include modemap/lcm_types/cpp)
else()
  set(_installed_include include)
endif()
target_include_directories(modemap_lcmtypes INTERFACE
  $<BUILD_INTERFACE:${_gen_dir}> $<INSTALL_INTERFACE:${_installed_include}>)
target_link_libraries(modemap_lcmtypes INTERFACE ${_lcm_target})
set_target_properties(modemap_lcmtypes PROPERTIES EXPORT_NAME messages)

if(DEFINED SKBUILD)
  # The wheel: modemap/lcm_types/{*.lcm, cpp/modemap_lcm/*.hpp, python/modemap_lcm/*.py}
  # (python/modemap/lcm/bindings.py loads the Python bindings from there).
  install(FILES ${_sources} DESTINATION modemap/lcm_types COMPONENT messages)
  install(FILES ${_headers} DESTINATION modemap/lcm_types/cpp/modemap_lcm COMPONENT messages)
  install(FILES ${_pyfiles} DESTINATION modemap/lcm_types/python/modemap_lcm COMPONENT messages)
  install(TARGETS modemap_lcmtypes EXPORT modemapMessagesTargets COMPONENT messages)
  install(EXPORT modemapMessagesTargets NAMESPACE modemap::
          DESTINATION modemap/lib/cmake/modemap COMPONENT messages)
else()
  include(GNUInstallDirs)
  install(FILES ${_sources} DESTINATION ${CMAKE_INSTALL_DATADIR}/modemap/lcm_types COMPONENT messages)
  install(FILES ${_headers} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/modemap_lcm COMPONENT messages)
  install(TARGETS modemap_lcmtypes EXPORT modemapMessagesTargets COMPONENT messages)
  install(EXPORT modemapMessagesTargets NAMESPACE modemap::
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/modemap COMPONENT messages)
  export(TARGETS modemap_lcmtypes NAMESPACE modemap::
         FILE ${PROJECT_BINARY_DIR}/modemapMessagesTargets.cmake)
endif()
