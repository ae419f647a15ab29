use super::*;
use crate::geometry::{BeamKind, Detector, Pose, Setup};
use crate::recon::circular_pose;
use nalgebra::{Point3, Vector3};
use rand::{RngExt, SeedableRng};

pub(super) fn small_setup(
    cols: usize,
    rows: usize,
    pixel_mm: f64,
    principal_px: [f64; 2],
) -> Setup {
    Setup {
        sdd_mm: 2160.0,
        detector: Detector {
            cols,
            rows,
            pixel_mm: [pixel_mm, pixel_mm * 1.1],
            principal_px,
        },
        robot: None,
        obstacles: Vec::new(),
    }
}

/// Rotated, translated poses (not a circle) seen by an off-centre detector.
fn odd_poses() -> Vec<Pose> {
    [
        ([0.0, 0.0, 90.0], [0.0, 0.0, 400.0]),
        ([20.0, -35.0, 70.0], [3.0, -4.0, 380.0]),
        ([-110.0, 80.0, 15.0], [-2.5, 1.5, 420.0]),
        ([45.0, 44.0, 46.0], [1.0, 6.0, 395.0]),
        ([170.0, -5.0, -120.0], [0.0, -3.0, 405.0]),
    ]
    .iter()
    .map(|&(a, t)| {
        Pose::from_json(&crate::geometry::PoseJson {
            rz_ry_rx_deg: a,
            t_mm: t,
        })
    })
    .collect()
}

fn random_vec(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..n).map(|_| rng.random::<f32>()).collect()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

pub(super) fn assert_adjoint(projector: &JosephProjector, what: &str) {
    let x = random_vec(projector.domain_len(), 1);
    let y = random_vec(projector.range_len(), 2);
    let mut ax = vec![0.0; projector.range_len()];
    let mut aty = vec![0.0; projector.domain_len()];
    projector.forward(&x, &mut ax);
    projector.adjoint(&y, &mut aty);
    let (lhs, rhs) = (dot(&ax, &y), dot(&x, &aty));
    assert!(lhs > 0.0, "{what}: no ray hit the volume");
    let rel = (lhs - rhs).abs() / lhs.abs();
    assert!(
        rel < 1e-5,
        "{what}: <Ax,y> = {lhs}, <x,A'y> = {rhs}, rel {rel:e}"
    );
}

/// Says on the test process's own stderr that a path was skipped: libtest captures the
/// `eprintln!` output of passing tests, so a plain `cargo test` would not show it.
pub(super) fn say_skipped(message: std::fmt::Arguments) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "SKIPPED: {message}");
}

/// The projector on each kernel path this CPU runs, with the path; a SKIPPED line for
/// each path it cannot run, so that no path passes untested without a word.
pub(super) fn on_each_path(
    projector: &JosephProjector,
    what: &str,
) -> Vec<(SimdPath, JosephProjector)> {
    SimdPath::ALL
        .into_iter()
        .filter_map(|path| {
            if path.is_available() {
                Some((path, projector.clone().with_simd(path).unwrap()))
            } else {
                say_skipped(format_args!(
                    "{what}: the {} kernels, which this CPU cannot run (it has: {})",
                    path.name(),
                    cpu_features().join(" ")
                ));
                None
            }
        })
        .collect()
}

/// That the path's own vector kernels did the bulk of the work (not the scalar fallback).
fn assert_vector_kernels_ran(path: SimdPath, counts: KernelCounts, what: &str) {
    let (setup, forward, back) = match path {
        SimdPath::Scalar => return,
        SimdPath::Avx2 => (counts.setup_avx2, counts.forward_avx2, counts.back_avx2),
        SimdPath::Avx512 => (
            counts.setup_avx512,
            counts.forward_avx512,
            counts.back_avx512,
        ),
    };
    let scalar = counts.forward_scalar + counts.back_scalar;
    assert!(
        setup > 0 && forward > 0 && back > 0 && forward + back > scalar,
        "{what}, {}: the vector kernels did not run: {counts:?}",
        path.name()
    );
}

fn anisotropic_grid() -> VolumeGrid {
    VolumeGrid {
        size: [21, 17, 26],
        voxel_mm: [0.5, 0.6, 0.45],
        origin_mm: [-4.0, -6.5, -5.0],
    }
}

#[test]
fn adjoint_identity_cone_rotated_translated_off_centre() {
    let setup = small_setup(37, 29, 2.5, [15.3, 11.8]);
    let geometries: Vec<_> = odd_poses()
        .iter()
        .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Cone))
        .collect();
    let projector = JosephProjector::new(&geometries, anisotropic_grid()).unwrap();
    for (path, projector) in on_each_path(&projector, "cone adjoint") {
        assert_adjoint(&projector, &format!("cone, {}", path.name()));
    }
}

#[test]
fn adjoint_identity_parallel() {
    let setup = small_setup(33, 31, 2.0, [17.2, 14.6]);
    let geometries: Vec<_> = odd_poses()
        .iter()
        .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Parallel))
        .collect();
    let grid = VolumeGrid::centred([24, 24, 24], 0.5, [0.7, -0.4, 1.1]).unwrap();
    let projector = JosephProjector::new(&geometries, grid).unwrap();
    assert_adjoint(&projector, "parallel");
    let projector = JosephProjector::new(&geometries, anisotropic_grid()).unwrap();
    assert_adjoint(&projector, "parallel, anisotropic");
}

#[test]
fn simd_and_scalar_kernels_agree() {
    let setup = small_setup(64, 24, 2.0, [30.5, 11.5]);
    let geometries: Vec<_> = odd_poses()
        .iter()
        .map(|p| ProjectionGeometry::from_pose(&setup, p, BeamKind::Cone))
        .collect();
    // Plus a circular scan whose rays are one voxel apart (the permute path's case).
    let circle = small_setup(40, 40, 2.7, [19.5, 19.5]);
    let geometries: Vec<_> = geometries
        .into_iter()
        .chain((0..12).map(|i| {
            let pose = circular_pose(i as f64 * 0.5, 400.0);
            ProjectionGeometry::from_pose(&circle, &pose, BeamKind::Cone)
        }))
        .collect();
    let grid = VolumeGrid::centred([30, 30, 30], 0.5, [0.0; 3]).unwrap();
    for grid in [anisotropic_grid(), grid] {
        assert_kernels_agree(&geometries, grid, "odd poses and a circle");
    }
}

/// Random cone and parallel frames, some with the source or the detector inside the
/// volume, the detector tilted and its principal point far off-centre.
fn random_geometries(seed: u64, count: usize) -> Vec<ProjectionGeometry> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut v = |scale: f64| {
        Vector3::new(
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
        ) * scale
    };
    (0..count)
        .map(|i| {
            let source = Point3::from(v(if i % 3 == 0 { 8.0 } else { 80.0 }));
            let beam = if i % 4 == 3 {
                Beam::Parallel { direction: v(2.0) }
            } else {
                Beam::Cone { source_mm: source }
            };
            ProjectionGeometry {
                beam,
                detector_origin_mm: Point3::from(v(if i % 5 == 0 { 6.0 } else { 90.0 })),
                u_mm: v(1.5),
                v_mm: v(1.5),
                cols: 29 + i % 7,
                rows: 9,
            }
        })
        .collect()
}

#[cfg(target_arch = "x86_64")]
#[test]
fn vector_ray_setup_is_bitwise_scalar() {
    let bits = |r: &Ray| {
        (
            r.axis,
            r.t_lo,
            r.t_hi,
            [r.a0, r.da, r.b0, r.db, r.weight_mm].map(f32::to_bits),
        )
    };
    let circle = small_setup(40, 6, 2.7, [19.5, 2.5]);
    let mut geometries = random_geometries(7, 60);
    geometries.extend((0..16).map(|i| {
        let pose = circular_pose(i as f64 * 0.4, 400.0);
        ProjectionGeometry::from_pose(&circle, &pose, BeamKind::Cone)
    }));
    geometries.extend(odd_poses().iter().map(|p| {
        ProjectionGeometry::from_pose(
            &small_setup(37, 29, 2.5, [15.3, 11.8]),
            p,
            BeamKind::Parallel,
        )
    }));
    let grids = [
        anisotropic_grid(),
        VolumeGrid::centred([30, 30, 30], 0.5, [0.0; 3]).unwrap(),
    ];
    for path in [SimdPath::Avx2, SimdPath::Avx512] {
        if !path.is_available() {
            say_skipped(format_args!(
                "bitwise ray setup of the {} path, which this CPU cannot run (it has: {})",
                path.name(),
                cpu_features().join(" ")
            ));
            continue;
        }
        let (mut vector, mut total, mut hits) = (0, 0, 0);
        for grid in grids {
            let projector = JosephProjector::new(&geometries, grid).unwrap();
            let (n, mm) = (grid.size, grid.voxel_mm);
            for (frame, lines) in projector.frames.iter().zip(&projector.lines) {
                // Every stretch of eight pixels of a row, and (AVX2, which sets up the
                // sheared lines) the frame's own groups.
                let mut groups: Vec<([i32; LANES], [i32; LANES])> = (0..frame.rows)
                    .flat_map(|row| {
                        (0..frame.cols - LANES + 1).map(move |col| {
                            let cols = std::array::from_fn(|lane| (col + lane) as i32);
                            (cols, [row as i32; LANES])
                        })
                    })
                    .collect();
                if path == SimdPath::Avx2 {
                    groups.extend(
                        (0..lines.count())
                            .flat_map(|line| lines.groups(line))
                            .filter(|g| g.count == LANES)
                            .map(|g| (g.col, g.row)),
                    );
                }
                for (cols, rows) in groups {
                    total += 1;
                    // SAFETY: the path's CPU features were checked above.
                    let group = unsafe {
                        match path {
                            SimdPath::Avx512 => {
                                avx512::rays(frame, n, mm, cols[0] as usize, rows[0] as usize)
                            }
                            _ => avx2::rays(frame, n, mm, &cols, &rows),
                        }
                    };
                    let Some(group) = group else {
                        continue;
                    };
                    vector += 1;
                    for (lane, ray) in group.iter().enumerate() {
                        let (col, row) = (cols[lane], rows[lane]);
                        let scalar = rays::ray(frame, n, mm, col, row);
                        assert_eq!(
                            bits(ray),
                            bits(&scalar),
                            "{}: lane {lane}, pixel ({col}, {row})",
                            path.name()
                        );
                        hits += (scalar.t_lo <= scalar.t_hi) as usize;
                    }
                }
            }
        }
        // Nearly all groups take the vector path, and many of their rays hit the grid.
        assert!(
            vector * 10 > total * 8,
            "{}: {vector} of {total} groups vectorised",
            path.name()
        );
        assert!(hits > 1000, "{}: {hits} rays hit", path.name());
    }
}

/// Forward and back projection of every kernel path this CPU runs against the scalar
/// kernels, on one thread and on two and three (other slab partitions, each with a seam
/// split in two halves, one of them written through a halo).
pub(super) fn assert_kernels_agree(
    geometries: &[ProjectionGeometry],
    grid: VolumeGrid,
    what: &str,
) {
    let projector = JosephProjector::new(geometries, grid).unwrap();
    let scalar = projector.clone().with_simd(SimdPath::Scalar).unwrap();
    let x = random_vec(projector.domain_len(), 11);
    let y = random_vec(projector.range_len(), 12);
    let mut plain = vec![0.0; projector.range_len()];
    scalar.forward(&x, &mut plain);
    let mut back_plain = vec![0.0; projector.domain_len()];
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    one_thread.install(|| scalar.adjoint(&y, &mut back_plain));
    assert!(plain.iter().filter(|&&v| v > 0.0).count() > plain.len() / 10);
    let close = |f: f32, p: f32| (f - p).abs() <= 1e-5 * p.abs().max(1.0);
    let pools = [1, 2, 3].map(|n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    });
    for (path, fast) in on_each_path(&projector, what) {
        let mut out = vec![0.0; projector.range_len()];
        fast.forward(&x, &mut out);
        for (i, (&f, &p)) in out.iter().zip(&plain).enumerate() {
            assert!(close(f, p), "{what}, {path:?} ray {i}: {f} vs {p}");
        }
        for pool in &pools {
            let mut back = vec![0.0; projector.domain_len()];
            pool.install(|| fast.adjoint(&y, &mut back));
            for (i, (&f, &p)) in back.iter().zip(&back_plain).enumerate() {
                assert!(
                    close(f, p),
                    "{what}, {path:?}, {} threads, back projection, voxel {i}: {f} vs {p}",
                    pool.current_num_threads()
                );
            }
        }
        assert_vector_kernels_ran(path, fast.kernel_counts(), what);
    }
}

#[test]
fn simd_kernels_agree_on_random_and_dense_geometry() {
    // Random frames: any driving axis, rays entering and leaving through any face,
    // sources and detectors inside the volume (partial rays), tilted detectors.
    let random = random_geometries(21, 40);
    assert_kernels_agree(&random, anisotropic_grid(), "random, anisotropic");
    let grid = VolumeGrid::centred([26, 26, 26], 0.5, [0.3, -0.2, 0.1]).unwrap();
    assert_kernels_agree(&random, grid, "random");
    // Circular scans whose neighbouring rays are about 1.1, 0.7 and 0.3 voxels apart
    // (distinct, pairwise-shared and many-shared window positions), with the
    // principal point off-centre so that rows straddle voxel rows at varying places.
    for pitch in [3.0, 1.9, 0.8] {
        let setup = small_setup(48, 30, pitch, [21.7, 9.3]);
        let geometries: Vec<_> = (0..24)
            .map(|i| {
                let pose = circular_pose(i as f64 * 0.27, 400.0);
                ProjectionGeometry::from_pose(&setup, &pose, BeamKind::Cone)
            })
            .collect();
        assert_kernels_agree(&geometries, grid, &format!("circle, pitch {pitch}"));
        assert_kernels_agree(
            &geometries,
            anisotropic_grid(),
            &format!("circle, pitch {pitch}, anisotropic"),
        );
    }
    let parallel: Vec<_> = odd_poses()
        .iter()
        .map(|p| {
            ProjectionGeometry::from_pose(
                &small_setup(40, 30, 0.6, [20.5, 14.0]),
                p,
                BeamKind::Parallel,
            )
        })
        .collect();
    assert_kernels_agree(&parallel, anisotropic_grid(), "parallel");
}

#[test]
fn slabs_partition_every_ray_exactly() {
    let grid = VolumeGrid::centred([26, 22, 31], 0.5, [0.3, -0.2, 0.1]).unwrap();
    let projector = JosephProjector::new(&random_geometries(5, 30), grid).unwrap();
    for threads in [2, 3, 8] {
        let slabs = projector.slabs(threads);
        assert!(slabs.len() > 1, "{threads} threads: one slab");
        assert_eq!(slabs[0].0, 0);
        assert_eq!(slabs.last().unwrap().1, grid.size[2] as i32 + 1);
        assert!(slabs.windows(2).all(|w| w[0].1 == w[1].0));
        assert!(slabs.iter().all(|s| s.1 - s.0 >= 3), "{slabs:?}");
        let mut planes = 0usize;
        for frame in &projector.frames {
            for row in 0..frame.rows {
                for col in 0..frame.cols {
                    let (col, row) = (col as i32, row as i32);
                    let ray = rays::ray(frame, grid.size, grid.voxel_mm, col, row);
                    let mut seen = 0;
                    for &(k0, k1) in &slabs {
                        let mut part = ray;
                        rays::clip_to_slab(&mut part, k0, k1);
                        for t in part.t_lo..=part.t_hi {
                            let z = if ray.axis == 2 {
                                t
                            } else {
                                (ray.b0 + t as f32 * ray.db) as i32
                            };
                            assert!((k0..k1).contains(&z), "plane {t} (z {z}) in {k0}..{k1}");
                        }
                        seen += (part.t_hi - part.t_lo + 1).max(0);
                    }
                    let all = (ray.t_hi - ray.t_lo + 1).max(0);
                    assert_eq!(seen, all, "col {col}, row {row}: planes over the slabs");
                    planes += all as usize;
                }
            }
        }
        assert!(planes > 10_000, "{planes} planes");
    }
}

/// The AVX2 slab clipping of eight rays gives the scalar clipping's planes in every lane,
/// on the rays of random views (groups of eight pixels along a row, of one driving axis)
/// and on every slab of the partitions for 2, 3 and 8 threads and of random ranges of
/// rows; and it settles by itself on nearly every group it is given.
#[cfg(target_arch = "x86_64")]
#[test]
fn avx2_slab_clipping_is_the_scalar_clipping() {
    if !SimdPath::Avx2.is_available() {
        say_skipped(format_args!(
            "the AVX2 slab clipping, which this CPU cannot run (it has: {})",
            cpu_features().join(" ")
        ));
        return;
    }
    let grid = VolumeGrid::centred([26, 22, 31], 0.5, [0.3, -0.2, 0.1]).unwrap();
    let projector = JosephProjector::new(&random_geometries(5, 30), grid).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(43);
    let mut slabs: Vec<(i32, i32)> = [2, 3, 8].iter().flat_map(|&t| projector.slabs(t)).collect();
    let rows = grid.size[2] as i32 + 1;
    slabs.extend((0..20).map(|_| {
        let k0 = rng.random_range(0..rows);
        (k0, rng.random_range(k0 + 1..=rows))
    }));
    let (mut groups, mut settled, mut cut, mut z_driven) = (0, 0, 0, 0);
    for frame in &projector.frames {
        for row in 0..frame.rows as i32 {
            for col0 in (0..frame.cols as i32 - LANES as i32).step_by(3) {
                let rays: [Ray; LANES] = std::array::from_fn(|lane| {
                    rays::ray(frame, grid.size, grid.voxel_mm, col0 + lane as i32, row)
                });
                if !same_axis(&rays) {
                    continue;
                }
                z_driven += (rays[0].axis == 2) as usize;
                for &(k0, k1) in &slabs {
                    let mut scalar = rays;
                    for ray in &mut scalar {
                        rays::clip_to_slab(ray, k0, k1);
                    }
                    let mut vector = rays;
                    groups += 1;
                    // SAFETY: AVX2 was checked above.
                    if !unsafe { avx2::clip_lanes(&mut vector, k0, k1) } {
                        assert!(
                            vector
                                .iter()
                                .zip(&rays)
                                .all(|(v, r)| (v.t_lo, v.t_hi) == (r.t_lo, r.t_hi)),
                            "an unsettled group was changed"
                        );
                        continue;
                    }
                    settled += 1;
                    for (lane, (v, s)) in vector.iter().zip(&scalar).enumerate() {
                        assert_eq!(
                            (v.t_lo, v.t_hi),
                            (s.t_lo, s.t_hi),
                            "frame row {row}, col {}, slab {k0}..{k1}: planes of {:?}",
                            col0 + lane as i32,
                            rays[lane]
                        );
                    }
                    cut += scalar
                        .iter()
                        .zip(&rays)
                        .filter(|(s, r)| s.t_lo <= s.t_hi && (s.t_lo, s.t_hi) != (r.t_lo, r.t_hi))
                        .count();
                }
            }
        }
    }
    assert!(groups > 1000, "{groups} groups");
    assert!(
        settled * 100 >= groups * 99,
        "{settled} of {groups} groups settled"
    );
    assert!(cut > 1000, "only {cut} rays were cut by a slab");
    assert!(z_driven > 20, "only {z_driven} z-driven groups");
}

#[test]
fn simd_paths_are_named_and_refused_where_missing() {
    assert_eq!(SimdPath::from_name("AVX2").unwrap(), SimdPath::Avx2);
    assert!(SimdPath::from_name("neon").is_err());
    assert!(SimdPath::Scalar.is_available());
    assert!(SimdPath::best_available().is_available());
    let projector = JosephProjector::new(&random_geometries(3, 2), anisotropic_grid()).unwrap();
    for path in SimdPath::ALL {
        let chosen = projector.clone().with_simd(path);
        assert_eq!(chosen.is_ok(), path.is_available(), "{path:?}");
        if let Err(e) = chosen {
            assert!(e.to_string().contains(path.name()), "{e}");
        }
    }
}

/// A ball of radius `radius_mm` at `centre_mm`, voxelised with 5³ sub-samples per voxel.
fn ball(grid: &VolumeGrid, centre_mm: Point3<f64>, radius_mm: f64) -> Vec<f32> {
    let sub = 5;
    let mut data = vec![0.0f32; grid.len()];
    for k in 0..grid.size[2] {
        for j in 0..grid.size[1] {
            for i in 0..grid.size[0] {
                let c = grid.voxel_centre_mm(i, j, k);
                let mut inside = 0;
                for (si, sj, sk) in
                    (0..sub * sub * sub).map(|s| (s % sub, s / sub % sub, s / sub / sub))
                {
                    let off = |n: usize, a: usize| {
                        ((n as f64 + 0.5) / sub as f64 - 0.5) * grid.voxel_mm[a]
                    };
                    let p = c + Vector3::new(off(si, 0), off(sj, 1), off(sk, 2));
                    if (p - centre_mm).norm() <= radius_mm {
                        inside += 1;
                    }
                }
                data[grid.index(i, j, k)] = inside as f32 / (sub * sub * sub) as f32;
            }
        }
    }
    data
}

#[test]
fn ball_projection_matches_analytic_chords() {
    let grid = VolumeGrid::centred([48, 48, 48], 0.5, [0.0, 0.0, 0.0]).unwrap();
    let centre = Point3::new(0.4, -0.3, 0.2);
    let radius = 9.0;
    let x = ball(&grid, centre, radius);
    let setup = small_setup(33, 33, 1.5, [16.0, 16.0]);
    for kind in [BeamKind::Cone, BeamKind::Parallel] {
        for angle_deg in [0.0f64, 30.0, 45.0, 100.0] {
            let pose = circular_pose(angle_deg.to_radians(), 400.0);
            let g = ProjectionGeometry::from_pose(&setup, &pose, kind);
            let projector = JosephProjector::new(&[g], grid).unwrap();
            let mut y = vec![0.0; projector.range_len()];
            projector.forward(&x, &mut y);
            let mut checked = 0;
            for row in 0..g.rows {
                for col in 0..g.cols {
                    let (start, dir) = g.ray(col as f64, row as f64);
                    let to_centre = centre - start;
                    let miss = (to_centre - dir * to_centre.dot(&dir)).norm();
                    // Central rays: within half the radius of the centre.
                    if miss > radius / 2.0 {
                        continue;
                    }
                    let chord = 2.0 * (radius * radius - miss * miss).sqrt();
                    let value = y[row * g.cols + col] as f64;
                    let rel = (value - chord).abs() / chord;
                    assert!(
                        rel < 0.01,
                        "{kind:?} {angle_deg}° pixel ({col}, {row}): {value} vs {chord} mm"
                    );
                    checked += 1;
                }
            }
            assert!(
                checked > 20,
                "{kind:?} {angle_deg}°: only {checked} central rays"
            );
        }
    }
}

/// Eight hand-placed rays through a random padded volume, through each path of the AVX2
/// window kernels: lanes on consecutive voxels, table shapes (one and two gaps), a built
/// spread, lanes out of order (decreasing, one below both end lanes), a shared voxel,
/// lanes one row up (and on three or four rows, which fall back), and planes that only
/// some lanes visit. With at most two planes per ray and, but for the shared voxel, at
/// most two weights per voxel, the vector kernels do the scalar kernels' operations: the
/// results must be bitwise equal.
#[cfg(target_arch = "x86_64")]
#[test]
fn avx2_window_paths_match_scalar_bitwise() {
    if !SimdPath::Avx2.is_available() {
        say_skipped(format_args!(
            "the AVX2 window kernels, which this CPU cannot run (it has: {})",
            cpu_features().join(" ")
        ));
        return;
    }
    let (sb, sd) = (40usize, 480usize);
    let volume = random_vec(sd * 8 + WINDOW_SLACK, 31);
    let layouts: [(&str, [i32; LANES], bool); 7] = [
        ("consecutive", [0, 1, 2, 3, 4, 5, 6, 7], true),
        ("one gap", [0, 1, 2, 4, 5, 6, 7, 8], true),
        ("two gaps", [0, 1, 3, 4, 5, 7, 8, 9], true),
        ("spread", [0, 2, 4, 6, 8, 10, 12, 13], true),
        ("decreasing", [7, 6, 5, 4, 3, 2, 1, 0], true),
        ("below the ends", [1, 0, 2, 3, 4, 5, 6, 7], true),
        ("shared voxel", [0, 1, 1, 2, 3, 4, 5, 6], false),
    ];
    // Rows 3 and 4: an end lane is not the minimum along b (a sheared line's zigzag);
    // rows 5 to 8: lanes on three and four rows (rising, falling, zigzag), which no
    // window holds, so that the fallbacks (gathers, ray by ray) meet the scalar kernels
    // bit for bit too.
    let rows: [[i32; LANES]; 9] = [
        [0; LANES],
        [0, 0, 0, 0, 1, 1, 1, 1],
        [0, 1, 0, 1, 0, 1, 0, 1],
        [1, 0, 1, 0, 1, 0, 1, 1],
        [1, 1, 0, 0, 0, 1, 1, 1],
        [0, 0, 1, 1, 1, 2, 2, 2],
        [2, 2, 2, 1, 1, 0, 0, 0],
        [0, 1, 2, 0, 1, 2, 0, 1],
        [0, 0, 1, 1, 2, 2, 3, 3],
    ];
    // (t_lo, t_hi) per lane: all on planes 3 and 4; lanes 0 and 1 a plane earlier; the
    // last lanes a plane later.
    let planes: [[(i32, i32); LANES]; 3] = [
        [(3, 4); LANES],
        [
            (2, 3),
            (2, 3),
            (3, 4),
            (3, 4),
            (3, 4),
            (3, 4),
            (3, 4),
            (3, 4),
        ],
        [
            (3, 3),
            (3, 3),
            (3, 3),
            (3, 3),
            (3, 3),
            (3, 4),
            (4, 4),
            (4, 4),
        ],
    ];
    let mut rng = rand::rngs::StdRng::seed_from_u64(32);
    for (name, at, bitwise) in layouts {
        for (r, row) in rows.iter().enumerate() {
            for (k, span) in planes.iter().enumerate() {
                let what = format!("{name}, rows {r}, planes {k}");
                let mut rays = [Ray::default(); LANES];
                for (lane, ray) in rays.iter_mut().enumerate() {
                    // Fractions away from the voxel edges over planes 2..=4.
                    *ray = Ray {
                        axis: 2,
                        t_lo: span[lane].0,
                        t_hi: span[lane].1,
                        a0: 3.0 + at[lane] as f32 + rng.random_range(0.1..0.85),
                        da: 0.01,
                        b0: 4.0 + row[lane] as f32 + rng.random_range(0.15..0.9),
                        db: -0.01,
                        weight_mm: rng.random_range(0.5..1.5),
                    };
                }
                let values: [f32; LANES] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                // SAFETY: AVX2 was checked above; every footprint lies well inside the
                // volume, which has WINDOW_SLACK floats after the planes.
                // Both kinds of window: for any pixel line, and for a detector row.
                let forward = unsafe {
                    [
                        avx2::forward_rays::<false>(&volume, &rays, sd, sb),
                        avx2::forward_rays::<true>(&volume, &rays, sd, sb),
                    ]
                };
                for (lane, ray) in rays.iter().enumerate() {
                    let scalar = forward_ray(&volume, ray, sd, sb);
                    for (kind, forward) in forward.iter().enumerate() {
                        assert_eq!(
                            forward[lane].to_bits(),
                            scalar.to_bits(),
                            "{what}, forward (row {kind}), lane {lane}: {} vs {scalar}",
                            forward[lane]
                        );
                    }
                }
                let mut vector = vec![0.0f32; volume.len()];
                let mut vector_row = vec![0.0f32; volume.len()];
                let mut plain = vec![0.0f32; volume.len()];
                // SAFETY: as above; nothing else writes these volumes.
                unsafe {
                    avx2::back_rays::<false>(vector.as_mut_ptr(), &rays, &values, sd, sb);
                    avx2::back_rays::<true>(vector_row.as_mut_ptr(), &rays, &values, sd, sb);
                    for (ray, &v) in rays.iter().zip(&values) {
                        back_ray(plain.as_mut_ptr(), ray, v, sd, sb);
                    }
                }
                for (i, (&p, (&v, &w))) in
                    plain.iter().zip(vector.iter().zip(&vector_row)).enumerate()
                {
                    for (kind, v) in [v, w].into_iter().enumerate() {
                        let same = if bitwise {
                            v.to_bits() == p.to_bits()
                        } else {
                            (v - p).abs() <= 1e-6 * p.abs().max(1.0)
                        };
                        assert!(same, "{what}, back (row {kind}), voxel {i}: {v} vs {p}");
                    }
                }
            }
        }
    }
}

/// The tiled transpositions between the grid's order and the transposed copy: on a plane
/// whose sides are not multiples of the tile, every value lands at its transposed place
/// (row i, float j + 1), nothing else in the rows is written, and adding the transpose
/// back gives the plane plus itself.
#[test]
fn tiled_transpositions_put_every_voxel_in_its_place() {
    let (ni, nj, stride) = (13usize, 37usize, 40usize);
    let plane = random_vec(ni * nj, 41);
    let mut rows = vec![f32::NAN; ni * stride];
    transpose_into(&plane, [ni, nj], stride, &mut rows);
    for i in 0..ni {
        for k in 0..stride {
            let v = rows[i * stride + k];
            if (1..=nj).contains(&k) {
                assert_eq!(v, plane[(k - 1) * ni + i], "row {i}, float {k}");
            } else {
                assert!(v.is_nan(), "row {i}, float {k} was written");
            }
        }
    }
    let mut back = plane.clone();
    transpose_from(&rows, [ni, nj], stride, &mut back);
    for (b, p) in back.iter().zip(&plane) {
        assert_eq!(*b, 2.0 * p);
    }
}
