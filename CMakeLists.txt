cmake_minimum_required(VERSION 3.18)
project(modemap VERSION 0.1.0 LANGUAGES C CXX)
# The C++ controller core, programs and Python extension join here (cpp/).
