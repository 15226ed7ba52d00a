(** * The monitor's row check on Flocq's IEEE 754 binary64 numbers (NaN, infinities, overflow).

    Monitor.v models each operation as [round] of the exact operation, which leaves out what an
    IEEE 754 machine does on overflow, with infinities and with NaN.  Here the same function is
    written on Flocq's [binary_float 53 1024] (IEEE 754 binary64) with round-to-nearest-even
    ([mode_NE]), Python's [<=] as "ordered and not greater", and Python's [0.0] as +0:

<<
    s = 0.0; for i: s = s + g[i] * qdot[i]; lhs = s * dt; rhs = gamma * (d - m)
    return lhs <= rhs - eps
>>

    [row_holds64_sound]: for finite inputs in the ranges of constants.toml, [row_holds64 = true]
    implies the exact real row — no overflow, infinity or NaN can arise on the way. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From Flocq Require Import Core IEEE754.BinarySingleNaN IEEE754.Binary IEEE754.Bits.
From QPSafe Require Import Constants Monitor.
Import ListNotations.
Open Scope R_scope.

Local Notation u := (/ 9007199254740992).
Local Notation h := (/ 1152921504606846976).

Definition b64 := binary_float 53 1024.
Local Notation val := (Binary.B2R 53 1024).
Local Notation finite := (Binary.is_finite 53 1024).

Definition fmul (x y : b64) : b64 := Binary.Bmult 53 1024 eq_refl eq_refl binop_nan_pl64 mode_NE x y.
Definition fadd (x y : b64) : b64 := Binary.Bplus 53 1024 eq_refl eq_refl binop_nan_pl64 mode_NE x y.
Definition fsub (x y : b64) : b64 := Binary.Bminus 53 1024 eq_refl eq_refl binop_nan_pl64 mode_NE x y.

(** Python's [x <= y] on floats: false when either is NaN. *)
Definition fle (x y : b64) : bool :=
  match Binary.Bcompare 53 1024 x y with Some Lt | Some Eq => true | _ => false end.

Definition fzero : b64 := @Binary.B754_zero 53 1024 false.   (* 0.0 *)

Fixpoint dot64 (s : b64) (l : list (b64 * b64)) : b64 :=
  match l with [] => s | (a, b) :: t => dot64 (fadd s (fmul a b)) t end.

(** [qpsafe.monitor.row_holds] on binary64. *)
Definition row_holds64 (g q : list b64) (dt d m gamma eps : b64) : bool :=
  fle (fmul (dot64 fzero (combine g q)) dt) (fsub (fmul gamma (fsub d m)) eps).

(** Round-to-nearest-even, as Monitor.v's [rnd]. *)
Definition tie_even : Z -> bool := fun x => negb (Z.even x).
Local Notation rndE := (rnd tie_even).

Lemma round_NE_is_rnd (x : R) :
  round radix2 (SpecFloat.fexp 53 1024) (round_mode mode_NE) x = rndE x.
Proof. reflexivity. Qed.

Lemma no_overflow (x : R) : Rabs x <= 1024 ->
  Rlt_bool (Rabs (round radix2 (SpecFloat.fexp 53 1024) (round_mode mode_NE) x)) (bpow radix2 1024) = true.
Proof.
  intros Hx. apply Rlt_bool_true. rewrite round_NE_is_rnd.
  pose proof (rnd_err tie_even x) as He.
  apply Rabs_le_inv in He. apply Rabs_le_inv in Hx as Hx'.
  assert (Hb : Rabs (rndE x) <= 1025).
  { apply Rabs_le. pose proof (Rabs_pos x). split; lra. }
  eapply Rle_lt_trans; [exact Hb|].
  apply Rlt_le_trans with (bpow radix2 11); [simpl; lra|]. apply bpow_le. lia.
Qed.

Lemma fmul_ok x y : finite x = true -> finite y = true -> Rabs (val x * val y) <= 1024 ->
  val (fmul x y) = rndE (val x * val y) /\ finite (fmul x y) = true.
Proof.
  intros Fx Fy Hb. pose proof (Binary.Bmult_correct 53 1024 eq_refl eq_refl binop_nan_pl64 mode_NE x y) as H.
  rewrite no_overflow in H by exact Hb. destruct H as (H1 & H2 & _).
  unfold fmul. split; [exact H1|]. rewrite H2, Fx, Fy. reflexivity.
Qed.

Lemma fadd_ok x y : finite x = true -> finite y = true -> Rabs (val x + val y) <= 1024 ->
  val (fadd x y) = rndE (val x + val y) /\ finite (fadd x y) = true.
Proof.
  intros Fx Fy Hb. pose proof (Binary.Bplus_correct 53 1024 eq_refl eq_refl binop_nan_pl64 mode_NE x y Fx Fy) as H.
  rewrite no_overflow in H by exact Hb. destruct H as (H1 & H2 & _). split; assumption.
Qed.

Lemma fsub_ok x y : finite x = true -> finite y = true -> Rabs (val x - val y) <= 1024 ->
  val (fsub x y) = rndE (val x - val y) /\ finite (fsub x y) = true.
Proof.
  intros Fx Fy Hb. pose proof (Binary.Bminus_correct 53 1024 eq_refl eq_refl binop_nan_pl64 mode_NE x y Fx Fy) as H.
  rewrite no_overflow in H by exact Hb. destruct H as (H1 & H2 & _). split; assumption.
Qed.

Lemma fle_ok x y : finite x = true -> finite y = true -> fle x y = true -> val x <= val y.
Proof.
  intros Fx Fy H. unfold fle in H. rewrite (Binary.Bcompare_correct 53 1024 x y Fx Fy) in H.
  destruct (Rcompare_spec (val x) (val y)); try discriminate; lra.
Qed.

Definition vals (l : list b64) : list R := map (fun x => val x) l.

Lemma combine_vals (g q : list b64) :
  map (fun p => (val (fst p), val (snd p))) (combine g q) = combine (vals g) (vals q).
Proof.
  revert q. induction g as [|a g IH]; intros [|b q]; simpl; try reflexivity. f_equal. apply IH.
Qed.

(** The binary64 sum is finite and equals Monitor.v's [dot_fl] on the values, while the partial
    sums stay below 10 per term (|g_i q_i| <= 8). *)
Lemma dot64_ok : forall (l : list (b64 * b64)) (k : nat) (s : b64),
  (forall a b, In (a, b) l -> finite a = true /\ finite b = true /\ Rabs (val a) <= 2 /\ Rabs (val b) <= 4) ->
  (k + length l <= 7)%nat -> finite s = true -> Rabs (val s) <= 10 * INR k ->
  finite (dot64 s l) = true /\
  val (dot64 s l) = dot_fl tie_even (val s) (map (fun p => (val (fst p), val (snd p))) l).
Proof.
  induction l as [|[a b] t IH]; intros k s Hin Hk Fs Hs; simpl; [split; [exact Fs|reflexivity]|].
  destruct (Hin a b (or_introl eq_refl)) as (Fa & Fb & Ha & Hb).
  assert (Hab : Rabs (val a * val b) <= 2 * 4) by (apply abs_mul_le; assumption).
  assert (Hk6 : INR k <= 6) by (replace 6 with (INR 6) by (simpl; lra); apply le_INR; simpl in Hk; lia).
  destruct (fmul_ok a b Fa Fb ltac:(lra)) as [Vp Fp].
  pose proof (rnd_close tie_even _ _ Hab) as Ep.
  assert (Hsum : Rabs (val s + val (fmul a b)) <= 10 * INR k + 9).
  { rewrite Vp. split_abs. apply Rabs_le. split; lra. }
  destruct (fadd_ok s (fmul a b) Fs Fp ltac:(lra)) as [Vs Fs'].
  pose proof (rnd_close tie_even _ _ Hsum) as Es.
  destruct (IH (S k) (fadd s (fmul a b))) as [IH1 IH2].
  - intros a' b' Hi. apply Hin. right. exact Hi.
  - simpl in Hk. lia.
  - exact Fs'.
  - rewrite S_INR. split_abs. apply Rabs_le. split; lra.
  - split; [exact IH1|]. rewrite IH2, Vs, Vp. reflexivity.
Qed.

Theorem row_holds64_sound (g q : list b64) (dt d m gamma eps : b64) :
  Forall (fun x => finite x = true) g -> Forall (fun x => finite x = true) q ->
  finite dt = true -> finite d = true -> finite m = true -> finite gamma = true ->
  val eps = Constants.eps -> finite eps = true ->
  in_range (vals g) (vals q) (val dt) (val d) (val m) (val gamma) ->
  row_holds64 g q dt d m gamma eps = true ->
  row_exact (vals g) (vals q) (val dt) (val d) (val m) (val gamma).
Proof.
  intros Fg Fq Fdt Fd Fm Fgam Veps Feps Hr Hacc.
  pose proof Hr as (Hlen & Hn & Hg & Hq & Hdt & Hd & Hm & Hgam).
  unfold max_terms, g_abs_max, qdot_abs_max, d_abs_max, m_min, m_max, gamma_min, gamma_max,
    dt_min, dt_max, dt_min_log2, dt_max_log2 in *.
  replace (bpow radix2 (-3)) with (/ 8) in Hdt by (simpl; lra).
  pose proof (bpow_gt_0 radix2 (-12)).
  assert (He : 0 < Constants.eps <= 1).
  { unfold Constants.eps, eps_log2. split; [apply bpow_gt_0|].
    replace 1 with (bpow radix2 0) by reflexivity. apply bpow_le. lia. }
  apply (monitor_row_sound_constants tie_even); [exact Hr|].
  unfold row_accepts, lhs_fl, rhs_fl.
  (* the sum *)
  set (l := combine g q).
  assert (Hin : forall a b, In (a, b) l ->
            finite a = true /\ finite b = true /\ Rabs (val a) <= 2 /\ Rabs (val b) <= 4).
  { intros a b Hi. rewrite Forall_forall in Fg, Fq, Hg, Hq.
    pose proof (in_combine_l _ _ _ _ Hi) as Ha. pose proof (in_combine_r _ _ _ _ Hi) as Hb.
    repeat split; [apply Fg; exact Ha|apply Fq; exact Hb|apply Hg|apply Hq];
      apply in_map with (f := fun x => val x); assumption. }
  assert (Hl : (0 + length l <= 7)%nat).
  { unfold l. rewrite combine_length. unfold vals in Hn. rewrite map_length in Hn. simpl.
    eapply Nat.le_trans; [apply Nat.le_min_l|exact Hn]. }
  assert (H0 : Rabs (val fzero) <= 10 * INR 0).
  { replace (val fzero) with 0 by reflexivity. rewrite Rabs_R0. simpl. lra. }
  destruct (dot64_ok l 0 fzero Hin Hl eq_refl H0) as [Fs Vs].
  unfold l in Vs. rewrite combine_vals in Vs. replace (val fzero) with 0 in Vs by reflexivity.
  unfold l in Fs. set (s := dot64 fzero (combine g q)) in *.
  (* bounds on the float values, from Monitor.v's error analysis *)
  destruct (dot_err tie_even (combine (vals g) (vals q)) 0 0 0
              (combine_bounds (vals g) (vals q) Hg Hq)) as [HS Herr].
  { rewrite combine_length. unfold vals in *. rewrite !map_length in *. lia. }
  { simpl. rewrite Rabs_R0. lra. }
  { simpl. rewrite Rminus_0_r, Rabs_R0. lra. }
  assert (HL7 : INR (0 + length (combine (vals g) (vals q))) <= 7).
  { replace 7 with (INR 7) by (simpl; lra). apply le_INR.
    rewrite combine_length. unfold vals in *. rewrite !map_length in *. lia. }
  rewrite <- Vs in Herr.
  assert (Hsv : Rabs (val s) <= 57).
  { split_abs. apply Rabs_le. split; lra. }
  assert (Hsdt : Rabs (val s * val dt) <= 57 * / 8) by (apply abs_mul_le; [exact Hsv|apply Rabs_le; lra]).
  destruct (fmul_ok s dt Fs Fdt ltac:(lra)) as [Vlhs Flhs].
  assert (Hdm : Rabs (val d - val m) <= 5) by (split_abs; apply Rabs_le; split; lra).
  destruct (fsub_ok d m Fd Fm ltac:(lra)) as [Vdm Fdm].
  pose proof (rnd_close tie_even _ _ Hdm) as Edm.
  assert (Hgdm : Rabs (val gamma * val (fsub d m)) <= 1 * 6).
  { apply abs_mul_le; [apply Rabs_le; lra|]. rewrite Vdm. split_abs. apply Rabs_le. split; lra. }
  destruct (fmul_ok gamma (fsub d m) Fgam Fdm ltac:(lra)) as [Vrhs Frhs].
  pose proof (rnd_close tie_even _ _ Hgdm) as Erhs.
  assert (Hre : Rabs (val (fmul gamma (fsub d m)) - val eps) <= 8).
  { rewrite Vrhs, Veps. split_abs. apply Rabs_le. split; lra. }
  destruct (fsub_ok _ eps Frhs Feps ltac:(lra)) as [Vr Fr].
  unfold row_holds64 in Hacc. fold l in Hacc. fold s in Hacc.
  pose proof (fle_ok _ _ Flhs Fr Hacc) as Hle.
  rewrite Vlhs, Vr, Vrhs, Vdm, Vs, Veps in Hle.
  unfold vals in Hle |- *. exact Hle.
Qed.
