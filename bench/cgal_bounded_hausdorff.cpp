// Bench only (bench/bench_certify.py --cgal): CGAL's bounded-error one-sided Hausdorff distance between two
// triangle meshes, both directions. CGAL's Polygon Mesh Processing is GPL: this program is compiled on the
// bench machine against Debian's libcgal-dev and never shipped or imported by the package.
//
//   cgal_bounded_hausdorff reference.obj actual.obj error_bound
// prints one JSON line: for each direction the value CGAL returns (its lower bound, the true one-sided
// distance lies within error_bound above it), the seconds it took and the CPU seconds (it is sequential).
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/distance.h>
#include <CGAL/Polygon_mesh_processing/IO/polygon_mesh_io.h>
#include <CGAL/Surface_mesh.h>

#include <chrono>
#include <cstdio>
#include <ctime>
#include <cstdlib>

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Mesh = CGAL::Surface_mesh<Kernel::Point_3>;
namespace PMP = CGAL::Polygon_mesh_processing;

static double directed(const Mesh& from, const Mesh& to, double bound, double& seconds, double& cpu) {
  const auto start = std::chrono::steady_clock::now();
  const std::clock_t ticks = std::clock();
  const double d = PMP::bounded_error_Hausdorff_distance<CGAL::Sequential_tag>(from, to, bound);
  cpu = static_cast<double>(std::clock() - ticks) / CLOCKS_PER_SEC;
  seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return d;
}

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: %s reference.obj actual.obj error_bound\n", argv[0]);
    return 2;
  }
  Mesh reference, actual;
  if (!PMP::IO::read_polygon_mesh(argv[1], reference) || !PMP::IO::read_polygon_mesh(argv[2], actual)) {
    std::fprintf(stderr, "cannot read the meshes as triangle meshes\n");
    return 2;
  }
  const double bound = std::atof(argv[3]);
  double t_ar = 0.0, t_ra = 0.0, c_ar = 0.0, c_ra = 0.0;
  const double ar = directed(actual, reference, bound, t_ar, c_ar);
  const double ra = directed(reference, actual, bound, t_ra, c_ra);
  std::printf("{\"actual_to_reference\": {\"value\": %.17g, \"seconds\": %.6f, \"cpu\": %.6f}, "
              "\"reference_to_actual\": {\"value\": %.17g, \"seconds\": %.6f, \"cpu\": %.6f}}\n",
              ar, t_ar, c_ar, ra, t_ra, c_ra);
  return 0;
}
