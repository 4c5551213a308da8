# The retargeting library: name and shape mapping, rotation transfer, resampling, on
# skeletons built in the tests (no foreign data in the repository). The suites that use the
# dataset's clips skip without them; the rest run on BandaiNamcoSkeleton() and synthetic
# motion.
walkgen_test(NAME retarget_skeleton_map_test LABEL unit
  SOURCES skeleton_map_test.cc
  LIBS walkgen::retarget walkgen::testing)

walkgen_test(NAME retarget_test LABEL unit
  SOURCES retarget_test.cc
  LIBS walkgen::retarget walkgen::testing)
