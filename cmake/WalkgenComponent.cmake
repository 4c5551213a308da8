# Include views: each component target sees its own folder and, through the usual usage
# requirements, the folders of the walkgen:: targets it links; nothing else. A view is a
# directory in the build tree holding one symlink, include-views/F/F -> <source>/F, so that
# -I include-views/F makes "F/..." resolve and no other folder of the source tree.
#
#   walkgen_component(<target> <folder> [NO_VIEW])
#
# Libraries get the view PUBLIC, header-only (INTERFACE) libraries INTERFACE, executables
# PRIVATE. Several targets of one folder share its view (server/: walkgen::metrics and
# walkgen::service). NO_VIEW registers the target for the layer check only (walkgen::proto,
# whose headers are generated into its binary dir).
#
# walkgen_check_layers(), called once after every component is added, compares each
# folder's walkgen:: links with its line in cmake/layers.txt (the table scripts/check-layers.sh
# reads too) and stops the configure on any difference.

set(WALKGEN_LAYERS_FILE ${CMAKE_SOURCE_DIR}/cmake/layers.txt)
set(WALKGEN_INCLUDE_VIEWS ${CMAKE_BINARY_DIR}/include-views)

# The view directory of <folder>, created (once) at configure time.
function(walkgen_include_view folder out_var)
  set(dir ${WALKGEN_INCLUDE_VIEWS}/${folder})
  if(IS_SYMLINK ${dir}/${folder})
    file(READ_SYMLINK ${dir}/${folder} current)
    if(NOT current STREQUAL ${CMAKE_SOURCE_DIR}/${folder})  # a build tree of a moved checkout
      file(REMOVE ${dir}/${folder})
    endif()
  endif()
  if(NOT IS_SYMLINK ${dir}/${folder})
    file(MAKE_DIRECTORY ${dir})
    file(CREATE_LINK ${CMAKE_SOURCE_DIR}/${folder} ${dir}/${folder} SYMBOLIC)
  endif()
  set(${out_var} ${dir} PARENT_SCOPE)
endfunction()

function(walkgen_component target folder)
  cmake_parse_arguments(C "NO_VIEW" "" "" ${ARGN})
  set_target_properties(${target} PROPERTIES WALKGEN_FOLDER ${folder})
  set_property(GLOBAL APPEND PROPERTY WALKGEN_COMPONENT_TARGETS ${target})
  if(C_NO_VIEW)
    return()
  endif()
  walkgen_include_view(${folder} view)
  get_target_property(type ${target} TYPE)
  if(type STREQUAL "INTERFACE_LIBRARY")
    target_include_directories(${target} INTERFACE ${view})
  elseif(type STREQUAL "EXECUTABLE")
    target_include_directories(${target} PRIVATE ${view})
  else()
    target_include_directories(${target} PUBLIC ${view})
  endif()
endfunction()

# Parses cmake/layers.txt into WALKGEN_LAYER_FOLDERS (the folders with a line) and
# WALKGEN_LAYER_<folder> (its dependencies), in the caller's scope. Per-file lines
# ("bench/bench_main.cc: tests") are exceptions for the include check only; skipped here.
function(walkgen_read_layers)
  file(STRINGS ${WALKGEN_LAYERS_FILE} lines)
  set(folders "")
  foreach(line IN LISTS lines)
    string(REGEX REPLACE "#.*" "" line "${line}")
    if(line MATCHES "^[ \t]*([a-z_0-9]+)[ \t]*:(.*)$")
      set(folder ${CMAKE_MATCH_1})
      string(STRIP "${CMAKE_MATCH_2}" deps)
      separate_arguments(deps UNIX_COMMAND "${deps}")
      list(APPEND folders ${folder})
      set(WALKGEN_LAYER_${folder} "${deps}" PARENT_SCOPE)
    endif()
  endforeach()
  set(WALKGEN_LAYER_FOLDERS "${folders}" PARENT_SCOPE)
endfunction()

function(walkgen_check_layers)
  walkgen_read_layers()
  get_property(targets GLOBAL PROPERTY WALKGEN_COMPONENT_TARGETS)
  set(errors "")
  set(seen_folders "")
  foreach(target IN LISTS targets)
    get_target_property(folder ${target} WALKGEN_FOLDER)
    list(APPEND seen_folders ${folder})
    if(NOT folder IN_LIST WALKGEN_LAYER_FOLDERS)
      string(APPEND errors "\n  ${target}: folder ${folder}/ has no line in cmake/layers.txt")
      continue()
    endif()
    # Direct links only, PUBLIC/PRIVATE/INTERFACE alike ($<LINK_ONLY:...> included).
    set(links "")
    foreach(prop LINK_LIBRARIES INTERFACE_LINK_LIBRARIES)
      get_target_property(value ${target} ${prop})
      if(value)
        list(APPEND links ${value})
      endif()
    endforeach()
    string(REGEX MATCHALL "walkgen::[A-Za-z_0-9]+" deps "${links}")
    list(REMOVE_DUPLICATES deps)
    foreach(dep IN LISTS deps)
      if(NOT TARGET ${dep})
        string(APPEND errors "\n  ${target}: links ${dep}, which is not a target")
        continue()
      endif()
      get_target_property(real ${dep} ALIASED_TARGET)
      if(NOT real)
        set(real ${dep})
      endif()
      get_target_property(dep_folder ${real} WALKGEN_FOLDER)
      if(NOT dep_folder)
        string(APPEND errors "\n  ${target}: links ${dep}, which is not a walkgen_component()")
      elseif(NOT dep_folder STREQUAL folder)
        list(APPEND linked_${folder} ${dep_folder})
        if(NOT dep_folder IN_LIST WALKGEN_LAYER_${folder})
          string(APPEND errors "\n  ${target} (${folder}/) links ${dep} (${dep_folder}/), "
                               "but '${folder}:' in cmake/layers.txt does not list ${dep_folder}")
        endif()
      endif()
    endforeach()
  endforeach()
  # And the other way: every folder listed is linked by some target of the folder.
  list(REMOVE_DUPLICATES seen_folders)
  foreach(folder IN LISTS seen_folders)
    foreach(dep IN LISTS WALKGEN_LAYER_${folder})
      if(NOT dep IN_LIST linked_${folder})
        string(APPEND errors "\n  cmake/layers.txt lists ${dep} for ${folder}/, "
                             "but no target in ${folder}/ links a walkgen:: target of ${dep}/")
      endif()
    endforeach()
  endforeach()
  if(errors)
    message(FATAL_ERROR "Layer table and CMake links disagree:${errors}")
  endif()
endfunction()
