# mpirun tests: mpi_comm's collectives must produce what loopback_comm produces, and the
# compositors must reproduce the serial renderer under real MPI, at P = 1, 2, 3, 5.
add_executable(mpi_comm_check mpi_comm_check.cpp)
target_link_libraries(mpi_comm_check PRIVATE swmpi swcore)
target_include_directories(mpi_comm_check PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/..)
if(MPIEXEC_EXECUTABLE)
  foreach(np 1 2 3 5)
    add_test(NAME mpi_comm_P${np}
             COMMAND ${MPIEXEC_EXECUTABLE} -np ${np} --oversubscribe --allow-run-as-root
                     --mca pml ob1 --mca btl self,vader $<TARGET_FILE:mpi_comm_check>)
    set_tests_properties(mpi_comm_P${np} PROPERTIES TIMEOUT 120 LABELS mpi)
  endforeach()
endif()
