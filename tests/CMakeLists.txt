# Every TEST_CASE is discovered as its own CTest test.
include(Catch)
file(GLOB UNIT_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/unit/*.cpp)
add_executable(conedem_tests ${UNIT_TEST_SOURCES})
target_link_libraries(conedem_tests PRIVATE conedem_server Catch2::Catch2)
target_compile_definitions(conedem_tests PRIVATE
  CONEDEM_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data"
  CONEDEM_REPO_DIR="${PROJECT_SOURCE_DIR}"
  CONEDEM_EXAMPLES_DIR="${PROJECT_SOURCE_DIR}/examples"
  CONEDEM_BINARY="$<TARGET_FILE:conedem>")
# The CLI tests run the built executable.
add_dependencies(conedem_tests conedem)
catch_discover_tests(conedem_tests PROPERTIES TIMEOUT 600)
