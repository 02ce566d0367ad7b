//! Kinematics benchmarks: FK, FK + Jacobian, one DLS step and a full DLS solve from a 5 cm / 5°
//! offset, for resdock's chain and, as an anchor, for the `k` crate on the same URDF.
//!
//! `cargo bench -p resdock-kinematics`. Before timing, the accuracy and iteration counts of both
//! solvers on the same cases are printed (our FK measures both).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use k_anchor as k;
use k_anchor::InverseKinematicsSolver;
use nalgebra::{Cholesky, Isometry3, Matrix6, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use resdock_kinematics::{kr210, pose_error, DlsSolver, IkSolver, SerialChain, KR210_HOME};

const URDF_PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/kr210_r2700_2.urdf");
const CASES: usize = 64;

/// (seed, target q, target pose): seeds whose tool pose is 5 cm / 5° (first order) from target.
fn cases(chain: &SerialChain) -> Vec<([f64; 6], [f64; 6], Isometry3<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut out = Vec::new();
    while out.len() < CASES {
        let mut q = [0.0; 6];
        for (qi, (&lo, &hi)) in q
            .iter_mut()
            .zip(chain.lower_limits().iter().zip(chain.upper_limits()))
        {
            *qi = rng.random_range(lo + 0.15..hi - 0.15);
        }
        let mut j = Matrix6::zeros();
        let target = chain.jacobian(&q, &mut j).unwrap();
        let mut d = Vector6::zeros();
        for i in 0..6 {
            d[i] = rng.random_range(-1.0..1.0);
        }
        let (u, w) = (
            d.fixed_rows::<3>(0).normalize(),
            d.fixed_rows::<3>(3).normalize(),
        );
        d.fixed_rows_mut::<3>(0).copy_from(&(u * 0.05));
        d.fixed_rows_mut::<3>(3).copy_from(&(w * 5f64.to_radians()));
        let Some(dq) = j.lu().solve(&d) else { continue };
        if dq.amax() > 0.6 {
            continue;
        }
        let mut seed = q;
        for i in 0..6 {
            seed[i] += dq[i];
        }
        if chain.within_limits(&seed) {
            out.push((seed, q, target));
        }
    }
    out
}

fn to_k(p: &Isometry3<f64>) -> k::Isometry3<f64> {
    let t = p.translation.vector;
    let r = p.rotation;
    k::Isometry3::from_parts(
        k::Translation3::new(t.x, t.y, t.z),
        k::UnitQuaternion::from_quaternion(k::nalgebra::Quaternion::new(r.w, r.i, r.j, r.k)),
    )
}

fn k_arm() -> k::SerialChain<f64> {
    let chain = k::Chain::<f64>::from_urdf_file(URDF_PATH).expect("k loads the URDF");
    let end = chain.find("link6-tool0").expect("tool0 joint");
    k::SerialChain::from_end(end)
}

fn report_accuracy(chain: &SerialChain, cases: &[([f64; 6], [f64; 6], Isometry3<f64>)]) {
    let mut ours = DlsSolver::default();
    let (mut it, mut ep, mut er, mut fails) = (0usize, 0f64, 0f64, 0usize);
    for (seed, _, target) in cases {
        match ours.solve(chain, seed, target) {
            Ok(s) => {
                it += s.iterations;
                ep = ep.max(s.position_error);
                er = er.max(s.rotation_error);
            }
            Err(_) => fails += 1,
        }
    }
    println!(
        "accuracy resdock DLS: {} cases, {fails} failed, mean iterations {:.2}, max position error {ep:.2e} m, max rotation error {er:.2e} rad",
        cases.len(),
        it as f64 / (cases.len() - fails) as f64
    );
    let arm = k_arm();
    let solver = k::JacobianIkSolver::new(1e-6, 1e-6, 1.0, 100);
    let (mut ep, mut er, mut fails, mut fk_err) = (0f64, 0f64, 0usize, 0f64);
    for (seed, q, target) in cases {
        arm.set_joint_positions_unchecked(q);
        let kt = arm.end_transform();
        let ours_t = chain.tip_pose(q).unwrap();
        fk_err = fk_err.max((kt.translation.vector - to_k(&ours_t).translation.vector).norm());
        arm.set_joint_positions_unchecked(seed);
        match solver.solve(&arm, &to_k(target)) {
            Ok(()) => {
                let sol = arm.joint_positions();
                let e = pose_error(&chain.tip_pose(&sol).unwrap(), target);
                ep = ep.max(e.fixed_rows::<3>(0).norm());
                er = er.max(e.fixed_rows::<3>(3).norm());
            }
            Err(_) => fails += 1,
        }
    }
    println!(
        "accuracy k JacobianIkSolver(1e-6, 1e-6, 1.0, 100): {} cases, {fails} failed, max position error {ep:.2e} m, max rotation error {er:.2e} rad; FK agreement with resdock {fk_err:.1e} m",
        cases.len()
    );
}

fn benches(c: &mut Criterion) {
    let chain = kr210().unwrap();
    let cases = cases(&chain);
    report_accuracy(&chain, &cases);
    let q = [0.3, -1.2, 1.0, 0.4, 0.6, -0.2];

    let mut g = c.benchmark_group("resdock");
    g.bench_function("fk_tip", |b| {
        b.iter(|| chain.tip_pose(black_box(&q)).unwrap())
    });
    let mut frames = [Isometry3::identity(); 6];
    g.bench_function("fk_all_frames", |b| {
        b.iter(|| chain.frames(black_box(&q), &mut frames).unwrap())
    });
    let mut jac = Matrix6::zeros();
    g.bench_function("fk_plus_jacobian", |b| {
        b.iter(|| chain.jacobian(black_box(&q), &mut jac).unwrap())
    });
    let mut jac_dyn = nalgebra::Matrix6xX::zeros(6);
    g.bench_function("fk_plus_jacobian_dynamic", |b| {
        b.iter(|| chain.jacobian(black_box(&q), &mut jac_dyn).unwrap())
    });
    let mut solver = DlsSolver::default();
    let step_target = cases[0].2;
    let mut next = [0.0; 6];
    g.bench_function("dls_step", |b| {
        b.iter(|| {
            solver
                .dls_step(&chain, black_box(&cases[0].0), &step_target, &mut next)
                .unwrap()
        })
    });
    let mut i = 0;
    g.bench_function("dls_solve_5cm_5deg", |b| {
        b.iter(|| {
            let (seed, _, target) = &cases[i % cases.len()];
            i += 1;
            let mut qq = *seed;
            solver.solve_in_place(&chain, target, &mut qq).unwrap()
        })
    });
    g.finish();

    let mut g = c.benchmark_group("k_anchor");
    let arm = k_arm();
    g.bench_function("fk_tip", |b| {
        b.iter(|| {
            arm.set_joint_positions_unchecked(black_box(&q));
            arm.end_transform()
        })
    });
    g.bench_function("fk_plus_jacobian", |b| {
        b.iter(|| {
            arm.set_joint_positions_unchecked(black_box(&q));
            k::jacobian(&arm)
        })
    });
    let ksolver = k::JacobianIkSolver::new(1e-6, 1e-6, 1.0, 100);
    let ktargets: Vec<_> = cases.iter().map(|(_, _, t)| to_k(t)).collect();
    let mut i = 0;
    g.bench_function("ik_solve_5cm_5deg", |b| {
        b.iter(|| {
            let n = i % cases.len();
            i += 1;
            arm.set_joint_positions_unchecked(&cases[n].0);
            let _ = ksolver.solve(&arm, &ktargets[n]);
        })
    });
    g.finish();

    // The 6×6 damped solve inside each DLS iteration: nalgebra fixed-size vs faer.
    let mut j = Matrix6::zeros();
    chain.jacobian(&KR210_HOME, &mut j).unwrap();
    let a = j * j.transpose() + Matrix6::identity() * 1e-4;
    let e = Vector6::new(0.01, -0.02, 0.03, 0.001, 0.002, -0.001);
    let mut g = c.benchmark_group("solve_6x6");
    g.bench_function("nalgebra_cholesky", |b| {
        b.iter(|| Cholesky::new(black_box(a)).unwrap().solve(&e))
    });
    let fa = faer::Mat::<f64>::from_fn(6, 6, |r, c| a[(r, c)]);
    let fe = faer::Col::<f64>::from_fn(6, |r| e[r]);
    g.bench_function("faer_llt", |b| {
        use faer::linalg::solvers::Solve;
        b.iter(|| black_box(&fa).llt(faer::Side::Lower).unwrap().solve(&fe))
    });
    g.finish();
}

criterion_group!(kinematics, benches);
criterion_main!(kinematics);
