//! The training loader's prefetch and its on-the-fly synthetic source: prefetching changes no
//! batch, the worker's errors and panics come back as errors and dropping never hangs,
//! `synth:SEED` serves exactly what `i2uv synth --seed SEED` writes (with photographic
//! backgrounds too), and a run on it resumes exactly.

mod common;

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use common::ctx;
use i2uv::data::{
    DataSpec, Dataset, Loader, LoaderOptions, SampleData, SampleSource, DEFAULT_SYNTH_EPOCH,
};
use i2uv::hand::HandModel;
use i2uv::model::weights::read_tensor_file;
use i2uv::synth::live::LiveSource;
use i2uv::synth::{
    write_dataset, Assets, DatasetFormat, Generator, PhotoLibrary, SynthConfig, WriteOptions,
};
use i2uv::train::checkpoint::CHECKPOINT_FILE;
use i2uv::train::log::{read_log, LogLine, LOG_FILE};
use i2uv::train::netcheck::{tiny_config, tiny_weights};
use i2uv::train::trainer::{TrainOptions, Trainer};
use i2uv::GpuContext;

const SEED: u64 = 7;
const SIZE: usize = 32;
const COUNT: u64 = 20;

fn temp_dir(name: &str) -> PathBuf {
    common::fresh_path(&format!("loader-test-{name}"))
}

/// `i2uv synth --seed 7 --size 32 --count 20` (16 samples per render batch, the default).
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = temp_dir("data");
        common::write_synth(&dir, SEED, SIZE, COUNT);
        dir
    })
}

fn model() -> &'static HandModel {
    static M: OnceLock<HandModel> = OnceLock::new();
    M.get_or_init(|| HandModel::generic().unwrap())
}

/// A renderer on a device of its own, as the trainer makes it (the loader's worker renders
/// while this thread submits).
fn live(count: usize) -> LiveSource {
    live_on(SynthConfig::new(SEED, SIZE), None, count)
}

fn live_on(config: SynthConfig, photos: Option<&Path>, count: usize) -> LiveSource {
    let device = GpuContext::new().unwrap();
    let assets = Assets::new(model().clone()).unwrap();
    let photos = photos.map(|p| PhotoLibrary::open(p).unwrap());
    LiveSource::new(&device, config, assets, photos, count).unwrap()
}

fn loader(source: Box<dyn SampleSource>, opts: LoaderOptions) -> Loader {
    Loader::from_source(ctx(), source, &model().template, None, opts).unwrap()
}

fn disk() -> Box<dyn SampleSource> {
    Box::new(Arc::new(Dataset::open(dataset()).unwrap()))
}

/// What a batch holds: indices, epoch, and its GPU tensors as bits.
#[derive(Debug, PartialEq)]
struct Seen {
    indices: Vec<usize>,
    epoch: u64,
    tensors: Vec<Vec<u32>>,
}

fn take(loader: &mut Loader, batches: usize) -> Vec<Seen> {
    (0..batches)
        .map(|_| {
            let b = loader.next_batch(ctx()).unwrap();
            let mut tensors = vec![
                b.image.download(ctx()).unwrap(),
                b.vertices.download(ctx()).unwrap(),
                b.joints.download(ctx()).unwrap(),
                b.mask.as_ref().unwrap().download(ctx()).unwrap(),
            ];
            tensors.extend(b.uv.iter().map(|t| t.download(ctx()).unwrap()));
            Seen {
                indices: b.indices,
                epoch: b.epoch,
                tensors: tensors
                    .into_iter()
                    .map(|t| t.iter().map(|x| x.to_bits()).collect())
                    .collect(),
            }
        })
        .collect()
}

fn options(batch: usize, prefetch: usize) -> LoaderOptions {
    LoaderOptions {
        mirror_left: true,
        seed: 3,
        prefetch,
        ..LoaderOptions::new(batch, SIZE)
    }
}

#[test]
fn prefetch_and_skipping_change_no_batch() {
    // Three epochs of two shuffled batches of 8 (4 samples left out of each), decoded in the
    // caller or 1 or 4 batches ahead.
    let serial = take(&mut loader(disk(), options(8, 0)), 6);
    let epochs: Vec<u64> = serial.iter().map(|b| b.epoch).collect();
    assert_eq!(epochs, [0, 0, 1, 1, 2, 2]);
    assert_ne!(
        serial[0].indices, serial[2].indices,
        "epochs are reshuffled"
    );
    for depth in [1, 4] {
        let ahead = take(&mut loader(disk(), options(8, depth)), 6);
        assert!(ahead == serial, "prefetch {depth} changed the batches");
    }
    // A resumed loader serves what the uninterrupted one did from there on.
    for depth in [0, 2] {
        let mut resumed = loader(disk(), options(8, depth));
        resumed.skip_batches(3).unwrap();
        assert!(take(&mut resumed, 3) == serial[3..], "prefetch {depth}");
        let err = resumed.skip_batches(1).unwrap_err().to_string();
        assert!(err.contains("before the first batch"), "{err}");
    }
}

/// The dataset, failing or panicking at one index, or slow.
struct Faulty {
    inner: Arc<Dataset>,
    fail_at: Option<usize>,
    panic_at: Option<usize>,
    delay: Duration,
}

impl SampleSource for Faulty {
    fn name(&self) -> String {
        "faulty".into()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn vertex_counts(&mut self) -> i2uv::Result<(usize, Option<usize>)> {
        self.inner.vertex_counts()
    }
    fn samples(&mut self, indices: &[usize]) -> i2uv::Result<Vec<SampleData>> {
        std::thread::sleep(self.delay);
        if indices.iter().any(|&i| Some(i) == self.panic_at) {
            panic!("sample {} exploded", self.panic_at.unwrap_or(0));
        }
        if let Some(i) = indices.iter().find(|&&i| Some(i) == self.fail_at) {
            return Err(i2uv::Error::InvalidArgument(format!(
                "sample {i} is unreadable"
            )));
        }
        self.inner.samples(indices)
    }
}

fn faulty(fail_at: Option<usize>, panic_at: Option<usize>, delay_ms: u64) -> Box<Faulty> {
    Box::new(Faulty {
        inner: Arc::new(Dataset::open(dataset()).unwrap()),
        fail_at,
        panic_at,
        delay: Duration::from_millis(delay_ms),
    })
}

#[test]
fn worker_errors_and_panics_come_back_as_errors_and_drop_never_hangs() {
    let unshuffled = |prefetch| LoaderOptions {
        shuffle: false,
        ..options(2, prefetch)
    };
    // Batch [2, 3] fails; the batches around it are served, in order.
    for prefetch in [0, 2] {
        let mut l = loader(faulty(Some(3), None, 0), unshuffled(prefetch));
        assert_eq!(l.next_batch(ctx()).unwrap().indices, [0, 1]);
        let err = l.next_batch(ctx()).map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("sample 3 is unreadable"), "{err}");
        assert_eq!(l.next_batch(ctx()).unwrap().indices, [4, 5]);
    }
    // A panic in the worker is an error naming it; the worker is gone after it.
    let mut l = loader(faulty(None, Some(2), 0), unshuffled(2));
    assert_eq!(l.next_batch(ctx()).unwrap().indices, [0, 1]);
    let err = l.next_batch(ctx()).map(|_| ()).unwrap_err().to_string();
    assert!(
        err.contains("panicked") && err.contains("sample 2 exploded"),
        "{err}"
    );
    let err = l.next_batch(ctx()).map(|_| ()).unwrap_err().to_string();
    assert!(err.contains("stopped"), "{err}");
    drop(l);
    // Dropping a loader with four slow batches in flight waits for one at most.
    let mut l = loader(faulty(None, None, 400), unshuffled(4));
    l.next_batch(ctx()).unwrap();
    let start = Instant::now();
    drop(l);
    let waited = start.elapsed();
    assert!(waited < Duration::from_millis(1200), "drop took {waited:?}");
}

fn same_sample(a: &SampleData, b: &SampleData) {
    let i = a.index;
    assert_eq!(a.index, b.index);
    assert_eq!(a.image.as_raw(), b.image.as_raw(), "{i}: image");
    assert_eq!(
        a.mask.as_ref().unwrap().as_raw(),
        b.mask.as_ref().unwrap().as_raw(),
        "{i}: mask"
    );
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let flat = |v: &[[f32; 3]]| bits(&v.concat());
    assert_eq!(
        bits(a.depth.as_ref().unwrap()),
        bits(b.depth.as_ref().unwrap()),
        "{i}: depth"
    );
    assert_eq!(a.k, b.k, "{i}: K");
    assert_eq!(a.side, b.side, "{i}: side");
    assert_eq!(flat(&a.joints3d), flat(&b.joints3d), "{i}: joints");
    assert_eq!(flat(&a.vertices), flat(&b.vertices), "{i}: vertices");
    assert_eq!(
        flat(a.vertices_fine.as_ref().unwrap()),
        flat(b.vertices_fine.as_ref().unwrap()),
        "{i}: fine vertices"
    );
}

#[test]
fn synth_seed_serves_exactly_what_i2uv_synth_writes() {
    let data = Dataset::open(dataset()).unwrap();
    let stored: Vec<SampleData> = (0..COUNT as usize)
        .map(|i| data.sample(i).unwrap())
        .collect();
    // Bit for bit, in any order (across render batches: 16 and up are the second), all at
    // once or one by one.
    let mut source = live(10);
    let rendered = source.samples(&[17, 0, 5, 16, 15, 3]).unwrap();
    let order: Vec<usize> = rendered.iter().map(|r| r.index).collect();
    assert_eq!(order, [17, 0, 5, 16, 15, 3]);
    for r in &rendered {
        same_sample(r, &stored[r.index]);
    }
    for i in [19, 1] {
        same_sample(&source.samples(&[i]).unwrap()[0], &stored[i]);
    }
    let err = source.samples(&[2, 2]).map(|_| ()).unwrap_err().to_string();
    assert!(err.contains("twice"), "{err}");
    assert!(
        stored.iter().any(|s| s.side == i2uv::hand::Side::Left),
        "the test wants a left hand (mirrored by the loader)"
    );

    // As batches (left hands mirrored on the way): epoch 0 of synth:7:10 is the dataset's
    // first ten samples in order, epoch 1 the next ten, as the dataset holds them.
    let in_order = |p| LoaderOptions {
        shuffle: false,
        ..options(2, p)
    };
    let from_disk = take(&mut loader(disk(), in_order(0)), 10);
    let stream = take(&mut loader(Box::new(live(10)), in_order(2)), 10);
    for (k, (a, b)) in stream.iter().zip(&from_disk).enumerate() {
        assert_eq!(a.indices, [2 * k, 2 * k + 1]);
        assert_eq!(a.epoch, k as u64 / 5);
        assert_eq!(a.indices, b.indices);
        assert!(a.tensors == b.tensors, "batch {:?} differs", a.indices);
    }
    // Resuming the stream: the position follows from the batch count alone.
    let mut resumed = loader(Box::new(live(10)), in_order(2));
    resumed.skip_batches(7).unwrap();
    assert!(take(&mut resumed, 1)[0] == stream[7]);
}

/// Two photographs of different structure (gradients, a checkerboard), one in a subfolder.
fn write_photos(dir: &Path) {
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    image::RgbImage::from_fn(90, 70, |x, y| {
        image::Rgb([(x * 2) as u8, (y * 3) as u8, (x + y) as u8])
    })
    .save(dir.join("a.png"))
    .unwrap();
    image::RgbImage::from_fn(64, 100, |x, y| {
        let v = if (x / 8 + y / 8) % 2 == 0 { 220 } else { 30 };
        image::Rgb([v, 255 - v, 90])
    })
    .save(dir.join("sub/b.png"))
    .unwrap();
}

/// Six samples of `config` written to `dir` by `i2uv synth`'s writer (two label shards).
fn write_six(config: &SynthConfig, photos: Option<&Path>, dir: &Path) -> Dataset {
    let _ = std::fs::remove_dir_all(dir);
    let mut g = Generator::new(
        ctx(),
        config.clone(),
        Assets::new(model().clone()).unwrap(),
        photos.map(|p| PhotoLibrary::open(p).unwrap()),
        i2uv::synth::sample::DEFAULT_BATCH,
    )
    .unwrap();
    let opts = WriteOptions {
        out: dir.to_path_buf(),
        count: 6,
        format: DatasetFormat::I2uv,
        overwrite: false,
        shard_size: 4,
    };
    write_dataset(ctx(), &mut g, &opts, &mut |_, _| {}).unwrap();
    Dataset::open(dir).unwrap()
}

#[test]
fn synth_with_backgrounds_serves_what_i2uv_synth_backgrounds_writes() {
    let photos = temp_dir("photos");
    write_photos(&photos);
    let mut config = SynthConfig::new(SEED, SIZE);
    config.photo_rate = 1.0;
    let dir = temp_dir("photo-data");
    let stored = write_six(&config, Some(&photos), &dir);

    let mut source = live_on(config, Some(&photos), 6);
    assert!(source.name().contains("2 photos"), "{}", source.name());
    let plain = live(6).samples(&[0, 1, 2, 3, 4, 5]).unwrap();
    for (r, p) in source
        .samples(&[0, 1, 2, 3, 4, 5])
        .unwrap()
        .iter()
        .zip(&plain)
    {
        same_sample(r, &stored.sample(r.index).unwrap());
        // Same scene, other background: the labels agree and the picture does not.
        assert_eq!(r.joints3d, p.joints3d);
        assert_ne!(
            r.image.as_raw(),
            p.image.as_raw(),
            "{}: no photograph",
            r.index
        );
    }

    // The trainer's options: a run renders its synth: samples on them, and a dataset on disk
    // (whose backgrounds are rendered in) refuses them.
    let config = tiny_config(SIZE);
    let weights = tiny_weights(&config, 4).unwrap();
    let opts = |data: &str, backgrounds: &Path| TrainOptions {
        backgrounds: Some(backgrounds.to_path_buf()),
        photo_rate: 0.25,
        epochs: 1,
        augment: None,
        max_steps: Some(1),
        prefetch: 0,
        ..common::train_options(DataSpec::parse(data).unwrap(), temp_dir("photo-run"))
    };
    let t = Trainer::new(ctx(), &weights, model().clone(), opts("synth:3:4", &photos)).unwrap();
    assert!(
        t.data_name().contains("2 photos, rate 0.25"),
        "{}",
        t.data_name()
    );
    let dir_arg = dir.display().to_string();
    let err = Trainer::new(ctx(), &weights, model().clone(), opts(&dir_arg, &photos))
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("--backgrounds") && err.contains("synth:"),
        "{err}"
    );
    let missing = photos.join("missing");
    let err = Trainer::new(
        ctx(),
        &weights,
        model().clone(),
        opts("synth:3:4", &missing),
    )
    .map(|_| ())
    .unwrap_err()
    .to_string();
    assert!(err.contains("missing"), "{err}");
    for d in [photos, dir] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_synergy_rate_gives_synth_and_train_the_same_poses() {
    // All named gestures: `i2uv synth --synergy-rate 0` and `train --synergy-rate 0` render
    // the same samples, and they are other poses than the default mix's.
    let mut config = SynthConfig::new(SEED, SIZE);
    config.synergy_rate = 0.0;
    let dir = temp_dir("gesture-data");
    let stored = write_six(&config, None, &dir);
    let meta = std::fs::read_to_string(dir.join("meta.json")).unwrap();
    assert!(meta.contains("\"synergy_rate\": 0.0"), "{meta}");
    let rate = format!(
        "\"distractor_rate\": {}",
        i2uv::synth::DEFAULT_DISTRACTOR_RATE
    );
    assert!(meta.contains(&rate), "{meta}");
    let scenes = std::fs::read_to_string(dir.join("scenes.jsonl")).unwrap();
    assert_eq!(scenes.lines().count(), 6);
    assert!(!scenes.contains("\"pose\":\"synergy\""), "{scenes}");

    let mut source = live_on(config, None, 6);
    assert!(
        source.name().contains("synergy rate 0"),
        "{}",
        source.name()
    );
    let indices = [0, 1, 2, 3, 4, 5];
    let default = live(6).samples(&indices).unwrap();
    let rendered = source.samples(&indices).unwrap();
    for r in &rendered {
        same_sample(r, &stored.sample(r.index).unwrap());
    }
    assert!(
        rendered
            .iter()
            .zip(&default)
            .any(|(a, b)| a.joints3d != b.joints3d),
        "the synergy rate changed no pose"
    );

    let config = tiny_config(SIZE);
    let weights = tiny_weights(&config, 4).unwrap();
    let opts = |data: &str, rate: f64| TrainOptions {
        synergy_rate: Some(rate),
        epochs: 1,
        augment: None,
        max_steps: Some(1),
        prefetch: 0,
        ..common::train_options(DataSpec::parse(data).unwrap(), temp_dir("gesture-run"))
    };
    let t = Trainer::new(ctx(), &weights, model().clone(), opts("synth:3:4", 0.0)).unwrap();
    assert!(
        t.data_name().contains("synergy rate 0"),
        "{}",
        t.data_name()
    );
    let err = Trainer::new(ctx(), &weights, model().clone(), opts("synth:3:4", 1.5))
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(err.contains("synergy rate 1.5"), "{err}");
    // A dataset on disk has its poses and pictures: a rate for them is refused, not ignored.
    let dir_arg = dir.display().to_string();
    let on_disk = |synergy, distractor, edge| TrainOptions {
        synergy_rate: synergy,
        distractor_rate: distractor,
        edge_rate: edge,
        ..opts(&dir_arg, 0.0)
    };
    for (options, flag) in [
        (on_disk(Some(0.0), None, None), "--synergy-rate 0"),
        (on_disk(None, Some(0.5), None), "--distractor-rate 0.5"),
        (on_disk(None, None, Some(0.3)), "--edge-rate 0.3"),
    ] {
        let err = Trainer::new(ctx(), &weights, model().clone(), options)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains(flag) && err.contains("synth:"), "{err}");
    }
    let rendered = TrainOptions {
        synergy_rate: None,
        edge_rate: Some(0.3),
        ..opts("synth:3:4", 0.0)
    };
    let t = Trainer::new(ctx(), &weights, model().clone(), rendered).unwrap();
    assert!(t.data_name().contains("edge rate 0.3"), "{}", t.data_name());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn data_arguments_parse_or_say_what_is_wrong() {
    assert_eq!(
        DataSpec::parse("synth:5").unwrap(),
        DataSpec::Synth {
            seed: 5,
            count: DEFAULT_SYNTH_EPOCH
        }
    );
    assert_eq!(
        DataSpec::parse("synth:5:300").unwrap(),
        DataSpec::Synth {
            seed: 5,
            count: 300
        }
    );
    assert_eq!(
        DataSpec::parse("synth:5:300").unwrap().to_string(),
        "synth:5:300"
    );
    for dir in ["data/train", "./synth:1", "synthetic"] {
        assert_eq!(DataSpec::parse(dir).unwrap(), DataSpec::Dir(dir.into()));
    }
    for (bad, says) in [
        ("synth:abc", "the seed 'abc'"),
        ("synth:", "the seed ''"),
        ("synth:-1", "the seed '-1'"),
        ("synth:1:0", "the count '0'"),
        ("synth:1:many", "the count 'many'"),
        ("synth:1:2:3", "'3' after the count"),
    ] {
        let err = DataSpec::parse(bad).unwrap_err().to_string();
        assert!(
            err.contains(says) && err.contains("synth:SEED:COUNT"),
            "{bad}: {err}"
        );
    }
    let out = common::i2uv_command(&["train", "--data", "synth:abc", "--out", "/tmp/unused"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("synth:abc") && err.contains("seed"), "{err}");
}

fn tensors(path: &Path) -> Vec<(String, Vec<u32>)> {
    let (_, t) = read_tensor_file(path).unwrap();
    t.into_iter()
        .map(|(k, p)| (k, p.data.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

#[test]
fn a_run_on_synth_data_resumes_exactly() {
    let config = tiny_config(64);
    let weights = tiny_weights(&config, 4).unwrap();
    let run = |out: PathBuf, max_steps: Option<u64>, resume: bool| {
        let opts = TrainOptions {
            max_steps,
            prefetch: 2,
            ..common::train_options(DataSpec::parse("synth:11:4").unwrap(), out.clone())
        };
        let mut t = Trainer::new(ctx(), &weights, model().clone(), opts).unwrap();
        assert_eq!(t.steps_per_epoch, 2);
        if resume {
            t.resume(&out.join(CHECKPOINT_FILE)).unwrap();
        }
        t.run(|_| {}).unwrap();
        t.step
    };
    let whole = temp_dir("synth-whole");
    assert_eq!(run(whole.clone(), None, false), 4);
    let split = temp_dir("synth-split");
    assert_eq!(run(split.clone(), Some(3), false), 3);
    assert_eq!(run(split.clone(), None, true), 4);
    let path = CHECKPOINT_FILE;
    assert!(
        tensors(&whole.join(path)) == tensors(&split.join(path)),
        "the resumed run's checkpoint differs"
    );
    let losses = |dir: &Path| -> Vec<u32> {
        read_log(&dir.join(LOG_FILE))
            .unwrap()
            .into_iter()
            .filter_map(|l| match l {
                LogLine::Step(s) => Some(s.loss.to_bits()),
                _ => None,
            })
            .collect()
    };
    assert_eq!(losses(&whole), losses(&split));
    assert_eq!(losses(&whole).len(), 4);
    for d in [whole, split] {
        let _ = std::fs::remove_dir_all(d);
    }
}
