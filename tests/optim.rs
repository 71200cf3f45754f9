//! Adam / AdamW on the GPU (train/optim.rs): several replayed steps against the f64 reference,
//! weight decay, EMA, the schedule, the state round trip, errors.

mod common;

use common::*;
use i2uv::cpu::{HostTensor, Rng};
use i2uv::train::optim::{adam_step_ref, cosine_lr, Adam, AdamConfig};
use i2uv::{Recorder, Shape, Tensor};

/// Sizes for both kernels: lengths that are not multiples of 4 (scalar) and that are (vec4),
/// none a multiple of the workgroup.
const SIZES: [usize; 5] = [1, 5, 36 * 3 * 3, 70_004, 70_001];

struct Host {
    w: Vec<f64>,
    m: Vec<f64>,
    v: Vec<f64>,
    ema: Vec<f64>,
}

struct Setup {
    names: Vec<String>,
    params: Vec<Tensor>,
    grads: Vec<Tensor>,
    host: Vec<Host>,
}

fn f64s(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

fn setup(rng: &mut Rng) -> Setup {
    let mut s = Setup {
        names: Vec::new(),
        params: Vec::new(),
        grads: Vec::new(),
        host: Vec::new(),
    };
    for (i, &len) in SIZES.iter().enumerate() {
        let w = random(Shape::flat(len), rng);
        s.names.push(format!("layer{i}.weight"));
        s.params.push(upload(&w));
        s.grads.push(poisoned(Shape::flat(len)));
        s.host.push(Host {
            w: f64s(&w.data),
            m: vec![0.0; len],
            v: vec![0.0; len],
            ema: f64s(&w.data),
        });
    }
    s
}

fn triples(s: &Setup) -> Vec<(String, Tensor, Tensor)> {
    (0..s.names.len())
        .map(|i| (s.names[i].clone(), s.params[i].clone(), s.grads[i].clone()))
        .collect()
}

/// Runs `steps` replays of one recorded step with fresh random gradients and a cosine schedule,
/// checking parameters, m, v and the EMA against the reference after every step.
fn run_against_reference(config: AdamConfig, ema: Option<f32>, steps: u64, seed: u64) {
    let mut rng = Rng::new(seed);
    let mut s = setup(&mut rng);
    let adam = Adam::new(ctx(), config, &triples(&s), ema).unwrap();
    let mut rec = Recorder::new(ctx());
    adam.record_step(&mut rec).unwrap();
    let recording = rec.finish().unwrap();
    assert_eq!(
        recording.dispatch_count(),
        SIZES.len(),
        "one dispatch per tensor"
    );
    for t in 1..=steps {
        let lr = cosine_lr(t, steps, 2, config.lr, config.lr * 0.1);
        adam.set_step(ctx(), t, lr).unwrap();
        for (i, h) in s.host.iter_mut().enumerate() {
            // Gradients of mixed scales, a few exactly 0.
            let g: Vec<f32> = (0..h.w.len())
                .map(|k| {
                    if k % 17 == 3 {
                        0.0
                    } else {
                        rng.normal() * 10f32.powi((k % 5) as i32 - 2)
                    }
                })
                .collect();
            s.grads[i].upload(ctx(), &g).unwrap();
            adam_step_ref(
                &config,
                t,
                lr as f64,
                &mut h.w,
                &f64s(&g),
                &mut h.m,
                &mut h.v,
                ema.map(|d| (h.ema.as_mut_slice(), d as f64)),
            );
        }
        recording.run(ctx()).unwrap();
        let state = adam.state(ctx()).unwrap();
        for (i, h) in s.host.iter().enumerate() {
            let name = &s.names[i];
            let what = format!("{name} step {t}");
            assert_close(
                &format!("{what} w"),
                &s.params[i].download(ctx()).unwrap(),
                &f32s(&h.w),
                1e-5,
            );
            let get = |suffix: &str| {
                state
                    .iter()
                    .find(|(n, _)| *n == format!("{name}{suffix}"))
                    .map(|(_, h)| h.data.clone())
            };
            assert_close(
                &format!("{what} m"),
                &get(".adam_m").unwrap(),
                &f32s(&h.m),
                1e-5,
            );
            assert_close(
                &format!("{what} v"),
                &get(".adam_v").unwrap(),
                &f32s(&h.v),
                1e-5,
            );
            match ema {
                Some(_) => {
                    assert_close(
                        &format!("{what} ema"),
                        &get(".ema").unwrap(),
                        &f32s(&h.ema),
                        1e-5,
                    );
                    assert_close(
                        "ema accessor",
                        &adam.ema(name).unwrap().download(ctx()).unwrap(),
                        &f32s(&h.ema),
                        1e-5,
                    );
                }
                None => {
                    assert!(get(".ema").is_none());
                    assert!(adam.ema(name).is_none());
                }
            }
        }
    }
}

#[test]
fn adam_matches_reference_over_steps() {
    run_against_reference(AdamConfig::default(), None, 6, 1);
    run_against_reference(
        AdamConfig {
            lr: 3e-2,
            ..AdamConfig::default()
        },
        None,
        4,
        2,
    );
}

#[test]
fn adamw_weight_decay_matches_reference() {
    let config = AdamConfig {
        lr: 1e-2,
        weight_decay: 0.05,
        ..AdamConfig::default()
    };
    run_against_reference(config, None, 5, 3);
}

#[test]
fn ema_matches_reference() {
    let config = AdamConfig {
        lr: 1e-2,
        weight_decay: 0.01,
        ..AdamConfig::default()
    };
    run_against_reference(config, Some(0.9), 5, 4);
}

/// PyTorch's first step is lr·g/(|g| + ε) ≈ lr·sign(g); with g = 0 only the decay acts.
#[test]
fn first_step_and_pure_decay() {
    let config = AdamConfig {
        lr: 0.1,
        weight_decay: 0.5,
        ..AdamConfig::default()
    };
    let mut rng = Rng::new(9);
    let w0 = random(Shape::flat(300), &mut rng);
    let w = upload(&w0);
    let g = random(Shape::flat(300), &mut rng);
    let grad = upload(&g);
    let adam = Adam::new(
        ctx(),
        config,
        &[("w".into(), w.clone(), grad.clone())],
        None,
    )
    .unwrap();
    let mut rec = Recorder::new(ctx());
    adam.record_step(&mut rec).unwrap();
    let recording = rec.finish().unwrap();
    recording.run(ctx()).unwrap();
    let got = w.download(ctx()).unwrap();
    let want: Vec<f32> = w0
        .data
        .iter()
        .zip(&g.data)
        .map(|(&w, &g)| w * (1.0 - 0.05) - 0.1 * g.signum())
        .collect();
    assert_close("first step", &got, &want, 1e-5);
    // Zero gradients from a fresh optimiser: w·(1 − lr·wd) per step, m = v = 0.
    let w2 = upload(&w0);
    let zero = Tensor::filled(ctx(), Shape::flat(300), 0.0, "zero grad").unwrap();
    let adam = Adam::new(ctx(), config, &[("w".into(), w2.clone(), zero)], None).unwrap();
    let mut rec = Recorder::new(ctx());
    adam.record_step(&mut rec).unwrap();
    let recording = rec.finish().unwrap();
    for t in 1..=3 {
        adam.set_step(ctx(), t, 0.1).unwrap();
        recording.run(ctx()).unwrap();
    }
    let want: Vec<f32> = w0.data.iter().map(|&w| w * 0.95f32.powi(3)).collect();
    assert_close("pure decay", &w2.download(ctx()).unwrap(), &want, 1e-6);
}

#[test]
fn cosine_schedule_values() {
    let (base, min) = (1e-3f32, 1e-5f32);
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-6 * b.abs().max(1e-12);
    // Warm-up: base/warmup at step 1, linear, peak at step = warmup.
    assert!(close(cosine_lr(1, 1000, 100, base, min), base / 100.0));
    assert!(close(cosine_lr(50, 1000, 100, base, min), base / 2.0));
    assert!(close(cosine_lr(100, 1000, 100, base, min), base));
    // Cosine: half way between warm-up and total is the mean, the end is min, and it stays.
    assert!(close(
        cosine_lr(550, 1000, 100, base, min),
        0.5 * (base + min)
    ));
    assert!(close(cosine_lr(1000, 1000, 100, base, min), min));
    assert!(close(cosine_lr(5000, 1000, 100, base, min), min));
    // Monotone after the peak.
    let lrs: Vec<f32> = (100..=1000)
        .map(|t| cosine_lr(t, 1000, 100, base, min))
        .collect();
    assert!(lrs.windows(2).all(|w| w[1] <= w[0]));
    // No warm-up: step 0 is the peak, no NaN.
    assert!(close(cosine_lr(0, 10, 0, base, min), base));
    assert!(cosine_lr(1, 10, 0, base, min) < base);
    // Warm-up as long as the run.
    assert!(close(cosine_lr(10, 10, 10, base, min), base));
}

/// state → load_state into a fresh optimiser over copies of the parameters: both then take the
/// same steps bit for bit.
#[test]
fn state_round_trip_continues_identically() {
    let config = AdamConfig {
        lr: 1e-2,
        weight_decay: 0.01,
        ..AdamConfig::default()
    };
    let mut rng = Rng::new(12);
    let a = setup(&mut rng);
    let adam_a = Adam::new(ctx(), config, &triples(&a), Some(0.99)).unwrap();
    let mut rec = Recorder::new(ctx());
    adam_a.record_step(&mut rec).unwrap();
    let step_a = rec.finish().unwrap();
    let grads: Vec<Vec<HostTensor>> = (0..5)
        .map(|_| {
            SIZES
                .iter()
                .map(|&n| random(Shape::flat(n), &mut rng))
                .collect()
        })
        .collect();
    for (t, g) in grads.iter().enumerate().take(3) {
        for (i, gi) in g.iter().enumerate() {
            a.grads[i].upload(ctx(), &gi.data).unwrap();
        }
        adam_a.set_step(ctx(), t as u64 + 1, 1e-2).unwrap();
        step_a.run(ctx()).unwrap();
    }
    let state = adam_a.state(ctx()).unwrap();
    assert_eq!(state.len(), 3 * SIZES.len());
    // B: parameters copied from A, zero moments until the state is loaded.
    let b_params: Vec<Tensor> = a
        .params
        .iter()
        .map(|p| upload(&p.to_host(ctx()).unwrap()))
        .collect();
    let b_grads: Vec<Tensor> = SIZES.iter().map(|&n| poisoned(Shape::flat(n))).collect();
    let b: Vec<(String, Tensor, Tensor)> = (0..SIZES.len())
        .map(|i| (a.names[i].clone(), b_params[i].clone(), b_grads[i].clone()))
        .collect();
    let adam_b = Adam::new(ctx(), config, &b, Some(0.99)).unwrap();
    // A checkpoint may hold other entries; they are ignored.
    let mut with_extra = state.clone();
    with_extra.push(("step".into(), HostTensor::zeros(Shape::flat(1))));
    adam_b.load_state(ctx(), &with_extra).unwrap();
    assert_eq!(adam_b.state(ctx()).unwrap(), state);
    let mut rec = Recorder::new(ctx());
    adam_b.record_step(&mut rec).unwrap();
    let step_b = rec.finish().unwrap();
    for (t, g) in grads.iter().enumerate().skip(3) {
        for (i, gi) in g.iter().enumerate() {
            a.grads[i].upload(ctx(), &gi.data).unwrap();
            b_grads[i].upload(ctx(), &gi.data).unwrap();
        }
        adam_a.set_step(ctx(), t as u64 + 1, 1e-2).unwrap();
        adam_b.set_step(ctx(), t as u64 + 1, 1e-2).unwrap();
        step_a.run(ctx()).unwrap();
        step_b.run(ctx()).unwrap();
    }
    for ((name, pa), pb) in a.names.iter().zip(&a.params).zip(&b_params) {
        let pa = pa.download(ctx()).unwrap();
        let pb = pb.download(ctx()).unwrap();
        assert!(
            pa.iter().zip(&pb).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{name}"
        );
    }
    assert_eq!(adam_a.state(ctx()).unwrap(), adam_b.state(ctx()).unwrap());

    // Bad states: missing entry, wrong size, unknown parameter, EMA into an optimiser without.
    let mut missing = state.clone();
    missing.remove(1);
    assert!(adam_b.load_state(ctx(), &missing).is_err());
    let mut wrong = state.clone();
    wrong[0].1 = HostTensor::zeros(Shape::flat(2));
    assert!(adam_b.load_state(ctx(), &wrong).is_err());
    let mut unknown = state.clone();
    unknown.push(("nope.adam_m".into(), HostTensor::zeros(Shape::flat(1))));
    assert!(adam_b.load_state(ctx(), &unknown).is_err());
    let no_ema = Adam::new(ctx(), config, &b, None).unwrap();
    assert!(no_ema.load_state(ctx(), &state).is_err());
    // Nothing was written by the failed loads.
    assert_eq!(adam_b.state(ctx()).unwrap(), adam_a.state(ctx()).unwrap());
}

#[test]
fn bad_arguments_are_errors() {
    let p = poisoned(Shape::flat(4));
    let g = poisoned(Shape::flat(4));
    let g5 = poisoned(Shape::flat(5));
    let ok = AdamConfig::default();
    let one = |g: &Tensor| vec![("p".to_string(), p.clone(), g.clone())];
    for bad in [
        AdamConfig { lr: -1.0, ..ok },
        AdamConfig { beta1: 1.0, ..ok },
        AdamConfig {
            beta2: f32::NAN,
            ..ok
        },
        AdamConfig { eps: 0.0, ..ok },
        AdamConfig {
            weight_decay: -0.1,
            ..ok
        },
    ] {
        assert!(Adam::new(ctx(), bad, &one(&g), None).is_err(), "{bad:?}");
    }
    assert!(Adam::new(ctx(), ok, &one(&g5), None).is_err());
    assert!(Adam::new(ctx(), ok, &one(&p), None).is_err());
    assert!(Adam::new(ctx(), ok, &one(&g), Some(1.5)).is_err());
    let g2 = poisoned(Shape::flat(4));
    // The same parameter under two names, and two parameters under one name.
    let twice = vec![
        ("p".to_string(), p.clone(), g.clone()),
        ("q".to_string(), p.clone(), g2.clone()),
    ];
    assert!(Adam::new(ctx(), ok, &twice, None).is_err());
    let q = poisoned(Shape::flat(4));
    let same_name = vec![
        ("p".to_string(), p.clone(), g.clone()),
        ("p".to_string(), q, g2),
    ];
    assert!(Adam::new(ctx(), ok, &same_name, None).is_err());
    let adam = Adam::new(ctx(), ok, &one(&g), None).unwrap();
    assert!(adam.set_step(ctx(), 0, 1e-3).is_err());
    assert!(adam.set_step(ctx(), 1, f32::INFINITY).is_err());
    assert_eq!(adam.names().collect::<Vec<_>>(), ["p"]);
}

/// Tracked tensors (batch norm's running statistics in training) follow the parameters' EMA
/// decay: checked against the f64 average over replayed steps whose values change between
/// steps, for a scalar and a vec4 length, and through the state and its restart.
#[test]
fn tracked_tensors_are_averaged_like_the_parameters() {
    let d = 0.8f32;
    let mut rng = Rng::new(31);
    let s = setup(&mut rng);
    let mut adam = Adam::new(ctx(), AdamConfig::default(), &triples(&s), Some(d)).unwrap();
    let lens = [7usize, 36];
    let names: Vec<String> = (0..lens.len())
        .map(|i| format!("bn{i}.running_var"))
        .collect();
    let values: Vec<HostTensor> = lens
        .iter()
        .map(|&n| random(Shape::flat(n), &mut rng))
        .collect();
    let tensors: Vec<Tensor> = values.iter().map(upload).collect();
    let named: Vec<(String, Tensor)> = names.iter().cloned().zip(tensors.clone()).collect();
    adam.track(ctx(), &named).unwrap();
    assert_eq!(adam.tracked_names().collect::<Vec<_>>(), names);
    let mut want: Vec<Vec<f64>> = values.iter().map(|v| f64s(&v.data)).collect();
    let mut rec = Recorder::new(ctx());
    adam.record_step(&mut rec).unwrap();
    let recording = rec.finish().unwrap();
    assert_eq!(recording.dispatch_count(), SIZES.len() + lens.len());
    for t in 1..=4u64 {
        adam.set_step(ctx(), t, 1e-3).unwrap();
        for g in &s.grads {
            g.upload(ctx(), &vec![0.5; g.shape().len()]).unwrap();
        }
        for (i, tensor) in tensors.iter().enumerate() {
            let x = random(Shape::flat(lens[i]), &mut rng);
            tensor.upload(ctx(), &x.data).unwrap();
            for (e, &v) in want[i].iter_mut().zip(&x.data) {
                *e = d as f64 * *e + (1.0 - d as f64) * v as f64;
            }
        }
        recording.run(ctx()).unwrap();
        for (i, name) in names.iter().enumerate() {
            let got = adam.ema(name).unwrap().download(ctx()).unwrap();
            assert_close(&format!("{name} step {t}"), &got, &f32s(&want[i]), 1e-6);
            // The tracked tensor itself is only read.
            assert_ne!(got, tensors[i].download(ctx()).unwrap());
        }
    }
    let state = adam.state(ctx()).unwrap();
    assert_eq!(state.len(), 3 * SIZES.len() + lens.len());
    let ema_of = |adam: &Adam, i: usize| adam.ema(&names[i]).unwrap().download(ctx()).unwrap();

    // Restored exactly from a state that has them; restarted from the tensor's value from one
    // written before they were tracked.
    let mut b = Adam::new(ctx(), AdamConfig::default(), &triples(&s), Some(d)).unwrap();
    b.track(ctx(), &named).unwrap();
    b.load_state(ctx(), &state).unwrap();
    for i in 0..lens.len() {
        assert_eq!(ema_of(&b, i), ema_of(&adam, i));
    }
    let untracked: Vec<(String, HostTensor)> = state
        .iter()
        .filter(|(n, _)| !n.contains("running_var"))
        .cloned()
        .collect();
    b.load_state(ctx(), &untracked).unwrap();
    for (i, tensor) in tensors.iter().enumerate() {
        assert_eq!(ema_of(&b, i), tensor.download(ctx()).unwrap());
    }
    // Only a tracked average may be missing.
    let mut no_moment = state.clone();
    no_moment.retain(|(n, _)| n != "layer0.weight.adam_v");
    assert!(b.load_state(ctx(), &no_moment).is_err());

    // Errors: no EMA, a name or buffer already registered or tracked.
    let mut plain = Adam::new(ctx(), AdamConfig::default(), &triples(&s), None).unwrap();
    assert!(plain.track(ctx(), &named).is_err());
    assert!(b.track(ctx(), &named[..1]).is_err(), "tracked twice");
    let other = upload(&random(Shape::flat(3), &mut rng));
    let param_name = vec![(s.names[0].clone(), other.clone())];
    assert!(b.track(ctx(), &param_name).is_err(), "a parameter's name");
    let param_buffer = vec![("x".to_string(), s.params[0].clone())];
    assert!(
        b.track(ctx(), &param_buffer).is_err(),
        "a parameter's buffer"
    );
    // A list that names one tensor twice is refused whole: nothing of it is tracked.
    let twice = vec![
        ("fresh".to_string(), other.clone()),
        ("again".to_string(), other.clone()),
    ];
    assert!(
        b.track(ctx(), &twice).is_err(),
        "one buffer twice in a list"
    );
    assert_eq!(b.tracked_names().count(), names.len());
    let fine = vec![("fresh".to_string(), other)];
    b.track(ctx(), &fine).unwrap();
    assert_eq!(b.tracked_names().count(), names.len() + 1);
}
