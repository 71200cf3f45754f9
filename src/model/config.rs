//! Network configurations (docs/conventions.md §2) and their `__metadata__` form.

use std::collections::HashMap;

use crate::error::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backbone {
    ResNet18,
    ResNet34,
    ResNet50,
}

impl Backbone {
    pub fn name(self) -> &'static str {
        match self {
            Backbone::ResNet18 => "resnet18",
            Backbone::ResNet34 => "resnet34",
            Backbone::ResNet50 => "resnet50",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "resnet18" => Some(Backbone::ResNet18),
            "resnet34" => Some(Backbone::ResNet34),
            "resnet50" => Some(Backbone::ResNet50),
            _ => None,
        }
    }

    /// Blocks per layer, as torchvision builds them.
    pub fn blocks(self) -> [usize; 4] {
        match self {
            Backbone::ResNet18 => [2, 2, 2, 2],
            Backbone::ResNet34 | Backbone::ResNet50 => [3, 4, 6, 3],
        }
    }

    pub fn bottleneck(self) -> bool {
        self == Backbone::ResNet50
    }

    /// Output channels per block relative to the layer width.
    pub fn expansion(self) -> usize {
        if self.bottleneck() {
            4
        } else {
            1
        }
    }
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelConfig {
    pub backbone: Backbone,
    /// Base width of the ResNet (torchvision: 64). An addition to the paper's configuration:
    /// narrower backbones (tests, `train --backbone-width`) keep its structure and names; absent
    /// in a file means 64.
    pub backbone_width: usize,
    /// Input size S, a multiple of 32.
    pub input_size: usize,
    /// Widths of the laterals E^1..E^5.
    pub encoder_widths: [usize; 5],
    /// Decoder widths `D[0]..D[4]` (`D[0]` at full resolution).
    pub decoder_widths: [usize; 5],
    /// SRNet widths w1, w2.
    pub sr_widths: [usize; 2],
    /// SRNet output = input + correction.
    pub sr_residual: bool,
    /// Name and hash of the UV layout the weights were trained for (`none` when untrained).
    pub template: String,
}

impl ModelConfig {
    pub fn paper() -> Self {
        Self {
            backbone: Backbone::ResNet50,
            backbone_width: 64,
            input_size: 256,
            encoder_widths: [64, 128, 256, 512, 1024],
            decoder_widths: [32, 64, 128, 256, 512],
            sr_widths: [64, 32],
            sr_residual: true,
            template: "none".into(),
        }
    }

    pub fn small() -> Self {
        Self {
            backbone: Backbone::ResNet18,
            backbone_width: 64,
            input_size: 128,
            encoder_widths: [16, 32, 64, 128, 256],
            decoder_widths: [8, 16, 32, 64, 128],
            sr_widths: [32, 16],
            sr_residual: true,
            template: "none".into(),
        }
    }

    pub fn named(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Self::paper()),
            "small" => Ok(Self::small()),
            other => Err(Error::InvalidArgument(format!(
                "unknown configuration '{other}' (expected 'paper' or 'small')"
            ))),
        }
    }

    /// A named configuration (`small`, `paper`), optionally with another backbone base width.
    pub fn named_with_width(name: &str, backbone_width: Option<usize>) -> Result<Self> {
        let mut config = Self::named(name)?;
        if let Some(width) = backbone_width {
            config.backbone_width = width;
            config.validate()?;
        }
        Ok(config)
    }

    /// Channels of the taps C1..C5.
    pub fn tap_channels(&self) -> [usize; 5] {
        let b = self.backbone_width;
        let e = self.backbone.expansion();
        [b, b * e, 2 * b * e, 4 * b * e, 8 * b * e]
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidArgument(m));
        if self.input_size == 0 || self.input_size % 32 != 0 {
            return bad(format!(
                "input_size {} is not a positive multiple of 32",
                self.input_size
            ));
        }
        if self.backbone_width == 0
            || self.encoder_widths.contains(&0)
            || self.decoder_widths.contains(&0)
            || self.sr_widths.contains(&0)
        {
            return bad("every width must be positive".into());
        }
        Ok(())
    }

    pub fn to_metadata(&self) -> HashMap<String, String> {
        let list = |v: &[usize]| {
            v.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        HashMap::from([
            ("format".into(), "i2uv".into()),
            ("backbone".into(), self.backbone.name().into()),
            ("backbone_width".into(), self.backbone_width.to_string()),
            ("input_size".into(), self.input_size.to_string()),
            ("encoder_widths".into(), list(&self.encoder_widths)),
            ("decoder_widths".into(), list(&self.decoder_widths)),
            ("sr_widths".into(), list(&self.sr_widths)),
            ("sr_residual".into(), self.sr_residual.to_string()),
            ("template".into(), self.template.clone()),
        ])
    }

    /// Reads a configuration from a weights file's metadata; `what` names the file in errors.
    pub fn from_metadata(meta: &HashMap<String, String>, what: &str) -> Result<Self> {
        let err = |m: String| Error::InvalidArgument(format!("{what}: metadata {m}"));
        let get = |k: &str| meta.get(k).ok_or_else(|| err(format!("lacks '{k}'")));
        if get("format")? != "i2uv" {
            return Err(err(format!(
                "'format' is '{}', expected 'i2uv'",
                meta["format"]
            )));
        }
        let int = |k: &str, v: &str| {
            v.trim()
                .parse::<usize>()
                .map_err(|_| err(format!("'{k}' = '{v}' is not an integer")))
        };
        fn array<const K: usize>(
            k: &str,
            v: &str,
            int: &dyn Fn(&str, &str) -> Result<usize>,
            err: &dyn Fn(String) -> Error,
        ) -> Result<[usize; K]> {
            let items = v
                .split(',')
                .map(|x| int(k, x))
                .collect::<Result<Vec<_>>>()?;
            items
                .try_into()
                .map_err(|_| err(format!("'{k}' = '{v}' must list {K} integers")))
        }
        let backbone = Backbone::parse(get("backbone")?)
            .ok_or_else(|| err(format!("'backbone' = '{}' is unknown", meta["backbone"])))?;
        let sr_residual = match meta.get("sr_residual").map(String::as_str) {
            None | Some("true") => true,
            Some("false") => false,
            Some(v) => return Err(err(format!("'sr_residual' = '{v}' is not true/false"))),
        };
        let config = Self {
            backbone,
            backbone_width: match meta.get("backbone_width") {
                Some(v) => int("backbone_width", v)?,
                None => 64,
            },
            input_size: int("input_size", get("input_size")?)?,
            encoder_widths: array("encoder_widths", get("encoder_widths")?, &int, &err)?,
            decoder_widths: array("decoder_widths", get("decoder_widths")?, &int, &err)?,
            sr_widths: array("sr_widths", get("sr_widths")?, &int, &err)?,
            sr_residual,
            template: meta
                .get("template")
                .cloned()
                .unwrap_or_else(|| "none".into()),
        };
        config.validate().map_err(|e| err(e.to_string()))?;
        Ok(config)
    }
}
