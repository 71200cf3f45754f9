//! The recorder: a recording replays, and its per-dispatch profile runs the same work, dispatch
//! by dispatch, naming each one's stage, layer label and kernel.

mod common;

use common::{assert_close, ctx, poisoned, random, rng, upload};
use i2uv::ops::elementwise::{binary, binary_ref, unary, unary_ref, Binary, Unary};
use i2uv::{Recorder, Shape};

#[test]
fn profile_runs_every_dispatch_and_names_it() {
    let ctx = ctx();
    let mut rng = rng(11);
    let shape = Shape::new(2, 5, 13, 13);
    let a = random(shape, &mut rng);
    let b = random(shape, &mut rng);
    let (ta, tb) = (upload(&a), upload(&b));
    let sum = poisoned(shape);
    let out = poisoned(shape);
    let mut rec = Recorder::new(ctx);
    rec.stage("first");
    rec.label("add");
    binary(&mut rec, Binary::Add, &ta, &tb, &sum).unwrap();
    rec.stage("second");
    rec.label("sigmoid");
    unary(&mut rec, Unary::Sigmoid, &sum, &out).unwrap();
    let recording = rec.finish().unwrap();

    let times = recording.profile(ctx).unwrap();
    assert_eq!(times.len(), recording.dispatch_count());
    let names: Vec<(&str, &str, &str)> = times
        .iter()
        .map(|t| (t.stage.as_str(), t.label.as_str(), t.file))
        .collect();
    assert_eq!(
        names,
        [
            ("first", "add", "elementwise_binary.wgsl"),
            ("second", "sigmoid", "elementwise_unary.wgsl")
        ]
    );
    assert!(times.iter().all(|t| t.ms.is_finite() && t.ms >= 0.0));
    let expected = unary_ref(Unary::Sigmoid, &binary_ref(Binary::Add, &a.data, &b.data));
    assert_close(
        "profiled add then sigmoid",
        &out.download(ctx).unwrap(),
        &expected,
        1e-5,
    );
}
